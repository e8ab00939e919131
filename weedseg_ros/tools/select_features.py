"""``weedseg_ros select-features``: paper 000's iterative feature-group selection and per-group comparison.

    weedseg_ros select-features --bag DIR [--bag DIR ...] [--labels gt|auto|FILE] [--groups range,colour,...]
                                [--out DIR] [--max-points N] [--C 10] [--gamma-factor 1] [--random-state S]

Procedure (paper 000, section 3): the classification success of every feature group alone is measured on a
held-out test set; the best group is selected; then each remaining group is added to the selection in turn
and the one that raises the success most is kept; and so on until every group is in.  Success is the
accuracy (or ``--metric mcc``) of an RBF SVM with fixed C / gamma (a grid search per step would multiply the
cost by the grid size; pass the parameters found by ``weedseg_ros train``).  The test set is the later half
of the frames (so train and test points do not come from the same scans) when there are at least two
frames, else a stratified random half.  Writes ``selection.md`` (tables) and ``selection.png`` (bars).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from weedseg_ros.core.features import ALL_GROUPS, FeatureConfig
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.errors import ConfigError, TrainingDataError
from weedseg_ros.tools.cli import add_params_argument, console_main

__all__ = [
    "SELECTION_GROUPS",
    "split_train_test",
    "make_svm_scorer",
    "score_group_sets",
    "per_group_scores",
    "iterative_selection",
    "selection_markdown",
    "plot_selection",
    "add_arguments",
    "run",
    "main",
]

SELECTION_GROUPS = ALL_GROUPS  # range, colour, gray, hog, fourier, laws, lbp
Scorer = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], float]


def split_train_test(frame: np.ndarray, labels: np.ndarray, test_fraction: float = 0.5,
                     random_state: int = 0, *, gap_frames: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Train / test row indices among labelled rows: later frames for testing, or a stratified random split.

    ``gap_frames`` frames between the two parts are left out (fewer when that would leave less than half the
    training frames): a lidar point is in ~10 consecutive integrated clouds (``max_scans``), so frames on either
    side of the cut share points.
    """
    if not 0.0 < test_fraction < 1.0:
        raise ConfigError(f"test_fraction={test_fraction} must be in (0, 1)")
    frame = np.asarray(frame)
    labels = np.asarray(labels)
    labelled = np.flatnonzero(np.isin(labels, (SOIL, CROP, WEED)))
    frames = np.unique(frame[labelled])
    if frames.size >= 2:
        n_test = max(1, int(round(frames.size * test_fraction)))
        test_frames = frames[frames.size - n_test :]
        gap = min(gap_frames, (frames.size - n_test) // 2)
        train_frames = frames[: max(frames.size - n_test - gap, 0)]
        is_test = np.isin(frame[labelled], test_frames)
        train, test = labelled[np.isin(frame[labelled], train_frames)], labelled[is_test]
        if np.unique(labels[train]).size >= 2 and test.size:
            return train, test
    rng = np.random.default_rng(random_state)
    train_parts, test_parts = [], []
    for code in np.unique(labels[labelled]):  # a loop over classes
        rows = rng.permutation(labelled[labels[labelled] == code])
        cut = int(round(rows.size * (1.0 - test_fraction)))
        train_parts.append(rows[:cut])
        test_parts.append(rows[cut:])
    return np.sort(np.concatenate(train_parts)), np.sort(np.concatenate(test_parts))


def make_svm_scorer(C: float = 10.0, gamma_factor: float = 1.0, *, metric: str = "accuracy",
                    max_points: int | None = 5000, random_state: int = 0) -> Scorer:
    """A scorer training an RBF SVM (fixed C, gamma = factor / n_features) and scoring it on the test rows."""
    from weedseg_ros.tools.metrics import classification_metrics
    from weedseg_ros.tools.training import train_svm

    if metric not in ("accuracy", "mcc"):
        raise ConfigError(f"metric={metric!r} is not accuracy or mcc")

    def score(X_train: np.ndarray, y_train: np.ndarray, X_test: np.ndarray, y_test: np.ndarray) -> float:
        grid = {"C": (float(C),), "gamma_factor": (float(gamma_factor),)}
        result = train_svm(X_train, y_train, grid, cv=0, random_state=random_state, max_points=max_points)
        predicted, _ = result.classifier.predict(X_test)
        return float(classification_metrics(y_test, predicted)[metric])

    return score


def score_group_sets(table: Any, labels: np.ndarray, group_sets: Sequence[Sequence[str]], scorer: Scorer,
                     train_rows: np.ndarray, test_rows: np.ndarray) -> list[float]:
    """Score of each set of feature groups (the table's columns of those groups) on the fixed split."""
    scores = []
    for groups in group_sets:  # a loop over candidate group sets (a handful per step)
        names = table.group_names(groups)
        if not names:
            raise TrainingDataError(f"the table has no features of groups {list(groups)}")
        index = [table.feature_names.index(n) for n in names]
        X = table.X[:, index]
        scores.append(scorer(X[train_rows], labels[train_rows], X[test_rows], labels[test_rows]))
    return scores


def _available_groups(table: Any, groups: Sequence[str]) -> list[str]:
    present = [g for g in groups if table.group_names([g])]
    if not present:
        raise TrainingDataError(f"the table holds none of the groups {list(groups)}")
    return present


def per_group_scores(table: Any, labels: np.ndarray, scorer: Scorer, train_rows: np.ndarray,
                     test_rows: np.ndarray, groups: Sequence[str] = SELECTION_GROUPS) -> dict[str, float]:
    """Each group on its own (paper 000 Figure 6 style comparison), for the groups the table holds."""
    present = _available_groups(table, groups)
    scores = score_group_sets(table, labels, [[g] for g in present], scorer, train_rows, test_rows)
    return dict(zip(present, scores))


def iterative_selection(table: Any, labels: np.ndarray, scorer: Scorer, train_rows: np.ndarray,
                        test_rows: np.ndarray, groups: Sequence[str] = SELECTION_GROUPS,
                        first_scores: Mapping[str, float] | None = None) -> list[dict[str, Any]]:
    """Greedy forward selection over groups; one step per group added.

    Each step: ``{"candidates": {group: score of selection + group}, "added": group, "selected": [...],
    "score": score}``.  Ties go to the group listed first in ``groups``.  ``first_scores`` (the per-group
    scores) saves recomputing step 1.
    """
    remaining = _available_groups(table, groups)
    selected: list[str] = []
    steps = []
    while remaining:
        if not selected and first_scores is not None and all(g in first_scores for g in remaining):
            scores = [first_scores[g] for g in remaining]
        else:
            scores = score_group_sets(table, labels, [selected + [g] for g in remaining], scorer, train_rows,
                                      test_rows)
        best = int(np.argmax(scores))  # first maximum: ties to the earlier group
        candidates = dict(zip(remaining, (float(v) for v in scores)))
        added = remaining.pop(best)
        selected.append(added)
        steps.append({"candidates": candidates, "added": added, "selected": list(selected),
                      "score": float(scores[best])})
    return steps


def selection_markdown(steps: Sequence[Mapping[str, Any]], per_group: Mapping[str, float], metric: str) -> str:
    """Tables of the per-group comparison and of the selection steps."""
    lines = ["# Feature-group selection (paper 000)", "", f"Score: {metric} on the held-out test set.", "",
             "## Each group alone", "", f"| group | {metric} |", "|---|---|"]
    for group, value in sorted(per_group.items(), key=lambda kv: -kv[1]):
        lines.append(f"| {group} | {value:.4f} |")
    lines += ["", "## Iterative selection", "", "| step | added | selection | score | candidates |",
              "|---|---|---|---|---|"]
    for i, step in enumerate(steps, 1):
        candidates = ", ".join(f"{g} {s:.3f}" for g, s in sorted(step["candidates"].items(), key=lambda kv: -kv[1]))
        lines.append(f"| {i} | {step['added']} | {' & '.join(step['selected'])} | {step['score']:.4f} | {candidates} |")
    return "\n".join(lines) + "\n"


def plot_selection(steps: Sequence[Mapping[str, Any]], per_group: Mapping[str, float], path: str | Path,
                   metric: str = "accuracy") -> Path:
    """Two bar charts: each group alone, and the score after each selection step ("... & group")."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    groups = sorted(per_group, key=lambda g: -per_group[g])
    left.bar(groups, [per_group[g] for g in groups], color="#4c72b0")
    left.set_title("each group alone")
    right.bar([("" if i == 0 else "... & ") + s["added"] for i, s in enumerate(steps)],
              [s["score"] for s in steps], color="#55a868")
    right.set_title("iterative selection")
    for ax in (left, right):
        ax.set_ylabel(metric)
        values = [b.get_height() for b in ax.patches]
        ax.set_ylim(max(0.0, min(values) - 0.05) if values else 0.0, 1.0)
        ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


# -------------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``weedseg_ros select-features``."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--bag", action="append", metavar="DIR", help="rosbag2 recording (repeatable)")
    source.add_argument("--table", metavar="FILE", help="a saved feature table (.npz) instead of bags")
    add_params_argument(parser)
    parser.add_argument("--labels", default="gt", metavar="gt|auto|FILE", help="training / test labels")
    parser.add_argument("--groups", default=",".join(SELECTION_GROUPS), metavar="GROUPS",
                        help="groups to compare (default: all seven)")
    parser.add_argument("--out", default="feature_selection", metavar="DIR", help="output directory")
    parser.add_argument("--metric", default="accuracy", choices=("accuracy", "mcc"))
    parser.add_argument("--max-points", type=int, default=5000, metavar="N", help="training points per fit")
    parser.add_argument("--C", type=float, default=10.0, help="SVM C")
    parser.add_argument("--gamma-factor", type=float, default=1.0, help="SVM gamma = factor / n_features")
    parser.add_argument("--random-state", type=int, default=0, metavar="S")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N")


def run(args: argparse.Namespace) -> int:
    """Run the comparison and the selection, write the table and the chart."""
    from weedseg_ros.tools.train import load_table
    from weedseg_ros.tools.training import resolve_labels

    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    config = FeatureConfig(groups=tuple(groups))
    table = load_table(args, config)
    labels = resolve_labels(table, args.labels, args.random_state)
    train_rows, test_rows = split_train_test(table.frame, labels, random_state=args.random_state)
    scorer = make_svm_scorer(args.C, args.gamma_factor, metric=args.metric, max_points=args.max_points,
                             random_state=args.random_state)
    per_group = per_group_scores(table, labels, scorer, train_rows, test_rows, config.resolved_groups)
    steps = iterative_selection(table, labels, scorer, train_rows, test_rows, config.resolved_groups, per_group)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "selection.md").write_text(selection_markdown(steps, per_group, args.metric), encoding="utf-8")
    plot_selection(steps, per_group, out / "selection.png", args.metric)
    (out / "selection.json").write_text(json.dumps({"per_group": per_group, "steps": steps}, indent=2),
                                        encoding="utf-8")
    print(" -> ".join(f"{s['added']} {s['score']:.3f}" for s in steps))
    print(f"wrote {out / 'selection.md'} and {out / 'selection.png'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros select-features``)."""
    return console_main("weedseg_ros select-features", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
