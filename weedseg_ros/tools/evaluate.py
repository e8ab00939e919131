"""``weedseg_ros evaluate``: metrics, plots and a Markdown report of a model on recordings.

    weedseg_ros evaluate --bag DIR [--bag DIR ...] --model model.npz --report OUT [--max-frames N]

``OUT`` is a directory (``report.md``, ``metrics.json`` and PNG plots are written into it) or a ``.md``
path (the plots go next to it).  Metrics: accuracy, Matthews correlation coefficient (multi-class),
per-class precision / recall / F1, the confusion matrix, the crop -> weed rate (crop points called weed:
the error that destroys crop plants) and the weed -> crop rate (weeds left standing), and per-feature Welch
t-tests plant (crop + weed) vs non-plant (soil) as in paper 001 Table II.  Points without ground truth
(NO_LABEL / UNKNOWN) are not scored; UNKNOWN predictions count as errors and are reported separately.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from weedseg_ros.core.labels import CLASS_COLOURS, CLASS_NAMES, CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import ConfigError, TrainingDataError
from weedseg_ros.tools.cli import add_params_argument, console_main

__all__ = [
    "confusion_matrix",
    "matthews_corrcoef",
    "classification_metrics",
    "welch_t_tests",
    "plot_confusion_matrix",
    "plot_top_view",
    "plot_feature_boxplots",
    "write_report",
    "evaluate_table",
    "add_arguments",
    "run",
    "main",
]

SCORED_CLASSES = (SOIL, CROP, WEED)
PREDICTED_CLASSES = (SOIL, CROP, WEED, UNKNOWN)


def confusion_matrix(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """(3, 4) int64 counts: rows true SOIL/CROP/WEED, columns predicted SOIL/CROP/WEED/UNKNOWN.

    Rows whose true label is not a scored class are left out."""
    y_true = np.asarray(y_true)
    y_pred = np.asarray(y_pred)
    if y_true.shape != y_pred.shape or y_true.ndim != 1:
        raise TrainingDataError(f"labels {y_true.shape} and predictions {y_pred.shape} differ")
    row = np.searchsorted(SCORED_CLASSES, y_true)
    col = np.searchsorted(PREDICTED_CLASSES, y_pred)
    scored = np.isin(y_true, SCORED_CLASSES) & np.isin(y_pred, PREDICTED_CLASSES)
    flat = row[scored] * len(PREDICTED_CLASSES) + col[scored]
    counts = np.bincount(flat, minlength=len(SCORED_CLASSES) * len(PREDICTED_CLASSES))
    return counts.reshape(len(SCORED_CLASSES), len(PREDICTED_CLASSES)).astype(np.int64)


def matthews_corrcoef(confusion: np.ndarray) -> float:
    """Multi-class MCC (Gorodkin's R_K) of a square confusion matrix; 0 when undefined."""
    c = np.asarray(confusion, np.float64)
    total = c.sum()
    correct = np.trace(c)
    true_sums, pred_sums = c.sum(axis=1), c.sum(axis=0)
    numerator = correct * total - true_sums @ pred_sums
    denominator = np.sqrt(total**2 - pred_sums @ pred_sums) * np.sqrt(total**2 - true_sums @ true_sums)
    return float(numerator / denominator) if denominator > 0 else 0.0


def _rate(numerator: float, denominator: float) -> float | None:
    return float(numerator / denominator) if denominator > 0 else None


def classification_metrics(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    """Accuracy, MCC, per-class precision / recall / F1, confusion matrix, crop->weed and weed->crop rates."""
    cm = confusion_matrix(y_true, y_pred)
    n = int(cm.sum())
    if n == 0:
        raise TrainingDataError("no points with ground truth SOIL/CROP/WEED to evaluate")
    # Square matrix for MCC: UNKNOWN predictions become a fourth predicted class with an empty true row.
    square = np.vstack([cm, np.zeros((1, cm.shape[1]), np.int64)])
    per_class = {}
    for i, code in enumerate(SCORED_CLASSES):
        tp = cm[i, i]
        precision = _rate(tp, cm[:, i].sum())
        recall = _rate(tp, cm[i].sum())
        if precision is None or recall is None:  # no prediction of / no true point of the class
            f1 = None
        else:
            f1 = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
        per_class[CLASS_NAMES[code]] = {
            "precision": precision, "recall": recall, "f1": f1, "support": int(cm[i].sum()),
        }
    crop, weed = SCORED_CLASSES.index(CROP), SCORED_CLASSES.index(WEED)
    return {
        "n_evaluated": n,
        "accuracy": float(np.trace(cm[:, :3]) / n),
        "mcc": matthews_corrcoef(square),
        "per_class": per_class,
        "confusion_matrix": cm.tolist(),
        "confusion_rows": [CLASS_NAMES[c] for c in SCORED_CLASSES],
        "confusion_columns": [CLASS_NAMES[c] for c in PREDICTED_CLASSES],
        "crop_to_weed_rate": _rate(cm[crop, weed], cm[crop].sum()),
        "weed_to_crop_rate": _rate(cm[weed, crop], cm[weed].sum()),
        "unknown_rate": float(cm[:, 3].sum() / n),
    }


def welch_t_tests(X: np.ndarray, feature_names: Sequence[str], y: np.ndarray) -> list[dict[str, Any]]:
    """Per feature: Welch's t statistic and p-value of plant (crop + weed) vs non-plant (soil), NaNs ignored."""
    from scipy import stats

    X = np.asarray(X, np.float64)
    y = np.asarray(y)
    if X.ndim != 2 or X.shape != (y.shape[0], len(feature_names)):
        raise TrainingDataError(f"X {X.shape} does not fit {y.shape} labels and {len(feature_names)} names")
    plant = np.isin(y, (CROP, WEED))
    soil = y == SOIL
    rows = []
    for j, name in enumerate(feature_names):  # a loop over features (tens), each test vectorised over points
        a, b = X[plant, j], X[soil, j]
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if a.size < 2 or b.size < 2 or (np.ptp(a) == 0 and np.ptp(b) == 0):
            t, p = float("nan"), float("nan")
        else:
            result = stats.ttest_ind(a, b, equal_var=False)
            t, p = float(result.statistic), float(result.pvalue)
        rows.append({
            "feature": name, "t": t, "p": p, "n_plant": int(a.size), "n_non_plant": int(b.size),
            "mean_plant": float(a.mean()) if a.size else float("nan"),
            "mean_non_plant": float(b.mean()) if b.size else float("nan"),
        })
    return rows


# ------------------------------------------------------------------------------------------------ plots


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _hex(code: int) -> str:
    return f"#{CLASS_COLOURS[code]:06x}"


def plot_confusion_matrix(metrics: Mapping[str, Any], path: str | Path) -> Path:
    """Confusion matrix (row-normalised colours, counts printed) as a PNG."""
    plt = _pyplot()
    cm = np.asarray(metrics["confusion_matrix"], np.float64)
    share = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
    fig, ax = plt.subplots(figsize=(5, 4))
    image = ax.imshow(share, cmap="Blues", vmin=0, vmax=1)
    for (i, j), value in np.ndenumerate(cm):
        ax.text(j, i, f"{int(value)}\n{share[i, j]:.1%}", ha="center", va="center",
                color="white" if share[i, j] > 0.5 else "black", fontsize=8)
    ax.set_xticks(range(cm.shape[1]), metrics["confusion_columns"])
    ax.set_yticks(range(cm.shape[0]), metrics["confusion_rows"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(f"accuracy {metrics['accuracy']:.3f}, MCC {metrics['mcc']:.3f}")
    fig.colorbar(image, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_top_view(xyz: np.ndarray, labels: np.ndarray, path: str | Path, title: str = "classified field",
                  max_points: int = 200000, random_state: int = 0) -> Path:
    """Top view (x, y) of the points coloured by class."""
    plt = _pyplot()
    xyz = np.asarray(xyz)
    labels = np.asarray(labels)
    if xyz.shape[0] > max_points:
        keep = np.sort(np.random.default_rng(random_state).choice(xyz.shape[0], max_points, replace=False))
        xyz, labels = xyz[keep], labels[keep]
    fig, ax = plt.subplots(figsize=(7, 5))
    for code in (SOIL, UNKNOWN, NO_LABEL, WEED, CROP):  # plants drawn last, on top
        rows = labels == code
        if rows.any():
            ax.scatter(xyz[rows, 0], xyz[rows, 1], s=1, c=_hex(code), label=CLASS_NAMES.get(code, "no label"),
                       linewidths=0)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(markerscale=8, loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_feature_boxplots(X: np.ndarray, feature_names: Sequence[str], y: np.ndarray, path: str | Path,
                          features: Sequence[str] | None = None, max_features: int = 12) -> Path:
    """Boxplots of features per true class (soil / crop / weed); default: the first ``max_features``."""
    plt = _pyplot()
    names = list(features) if features is not None else list(feature_names)[:max_features]
    columns = [list(feature_names).index(n) for n in names]
    n_cols = min(4, max(1, len(names)))
    n_rows = int(np.ceil(len(names) / n_cols))
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(3.2 * n_cols, 2.6 * n_rows), squeeze=False)
    for ax, name, j in zip(axes.reshape(-1), names, columns):
        groups = [X[(y == code) & np.isfinite(X[:, j]), j] for code in SCORED_CLASSES]
        ax.boxplot(groups, showfliers=False, showmeans=True)
        ax.set_xticks(range(1, 4), [CLASS_NAMES[c] for c in SCORED_CLASSES])
        ax.set_title(name, fontsize=9)
    for ax in axes.reshape(-1)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


# ----------------------------------------------------------------------------------------------- report


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, float):
        if not np.isfinite(value):
            return "n/a"
        return f"{value:.{digits}g}" if abs(value) < 1e-3 and value != 0 else f"{value:.{digits}f}"
    return str(value)


def confusion_markdown(metrics: Mapping[str, Any]) -> list[str]:
    """The confusion matrix of :func:`classification_metrics` as Markdown table lines."""
    lines = ["| true \\ predicted | " + " | ".join(metrics["confusion_columns"]) + " |",
             "|---" * (len(metrics["confusion_columns"]) + 1) + "|"]
    for name, row in zip(metrics["confusion_rows"], metrics["confusion_matrix"]):
        lines.append(f"| {name} | " + " | ".join(str(v) for v in row) + " |")
    return lines


def write_report(path: str | Path, metrics: Mapping[str, Any], t_tests: Sequence[Mapping[str, Any]],
                 plots: Mapping[str, str | Path], model_info: Mapping[str, Any] | None = None) -> Path:
    """Markdown report: summary metrics, per-class table, confusion matrix, t-tests, plot links."""
    path = Path(path)
    lines = ["# weedseg_ros evaluation", ""]
    if model_info:
        lines += ["## Model", ""] + [f"- {k}: {v}" for k, v in model_info.items()] + [""]
    lines += [
        "## Summary", "",
        "Per-point predictions of the classifier, before the plant-object vote that the classifier node applies",
        "(`component_radius`): what reaches the manipulator is scored by `make demo` on whole clouds.", "",
        f"- points evaluated: {metrics['n_evaluated']}",
        f"- accuracy: {_fmt(metrics['accuracy'])}",
        f"- MCC: {_fmt(metrics['mcc'])}",
        f"- crop -> weed rate (crop called weed): {_fmt(metrics['crop_to_weed_rate'])}",
        f"- weed -> crop rate (weed left standing): {_fmt(metrics['weed_to_crop_rate'])}",
        f"- unknown predictions: {_fmt(metrics['unknown_rate'])}", "",
        "## Per class", "", "| class | precision | recall | F1 | support |", "|---|---|---|---|---|",
    ]
    for name, row in metrics["per_class"].items():
        lines.append(f"| {name} | {_fmt(row['precision'])} | {_fmt(row['recall'])} | {_fmt(row['f1'])} | {row['support']} |")
    lines += ["", "## Confusion matrix (rows true, columns predicted)", ""] + confusion_markdown(metrics)
    lines += ["", "## Welch t-tests, plant (crop + weed) vs non-plant (soil)", "",
              "| feature | t | p | mean plant | mean non-plant |", "|---|---|---|---|---|"]
    for row in t_tests:
        lines.append(f"| {row['feature']} | {_fmt(row['t'])} | {_fmt(row['p'])} | {_fmt(row['mean_plant'])} | "
                     f"{_fmt(row['mean_non_plant'])} |")
    if plots:
        lines += ["", "## Plots", ""]
        for title, plot in plots.items():
            relative = Path(plot).name if Path(plot).parent == path.parent else str(plot)
            lines.append(f"![{title}]({relative})")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def evaluate_table(model: Any, table: Any, out_dir: str | Path, *, report_name: str = "report.md",
                   unknown_below: float = 0.0, boxplot_features: Sequence[str] | None = None) -> dict[str, Any]:
    """Predict ``table`` with a :class:`TrainedModel`, write plots + report into ``out_dir``; return metrics."""
    from weedseg_ros.core.model_file import check_colour_reference, check_features, reference_digest

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # Same names computed with other parameters, or from images matched to another reference, are other features.
    check_features(model, table.feature_names, feature_config=table.feature_config)
    check_colour_reference(model, table.feature_names, table.feature_config, reference_digest(table.colour_reference))
    labels, confidence = model.classifier.predict(table.X, unknown_below=unknown_below)
    metrics = classification_metrics(table.gt_label, labels)
    metrics["mean_confidence"] = float(np.mean(confidence)) if confidence.size else None
    t_tests = welch_t_tests(table.X, table.feature_names, table.gt_label)
    plots = {
        "confusion matrix": plot_confusion_matrix(metrics, out_dir / "confusion_matrix.png"),
        "top view, predicted": plot_top_view(table.xyz, labels, out_dir / "top_view_predicted.png",
                                             "predicted classes"),
        "top view, ground truth": plot_top_view(table.xyz, table.gt_label, out_dir / "top_view_truth.png",
                                                "ground truth"),
    }
    if boxplot_features is None:  # the most discriminative features by |t|
        ranked = sorted((r for r in t_tests if np.isfinite(r["t"])), key=lambda r: -abs(r["t"]))
        boxplot_features = [r["feature"] for r in ranked[:12]] or list(table.feature_names[:12])
    plots["feature boxplots"] = plot_feature_boxplots(table.X, table.feature_names, table.gt_label,
                                                      out_dir / "feature_boxplots.png", boxplot_features)
    summary = model.metadata.get("training", {}) if hasattr(model, "metadata") else {}
    model_info = {"kind": model.kind, "features": len(model.feature_names),
                  "trained on points": summary.get("n_train", "n/a"),
                  "support-vector fraction": _fmt(summary.get("support_vector_fraction"))}
    write_report(out_dir / report_name, metrics, t_tests, plots, model_info)
    (out_dir / "metrics.json").write_text(json.dumps({"metrics": metrics, "t_tests": t_tests}, indent=2,
                                                     default=lambda v: None), encoding="utf-8")
    return {"metrics": metrics, "t_tests": t_tests, "plots": {k: str(v) for k, v in plots.items()}}


# -------------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``weedseg_ros evaluate``."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--bag", action="append", metavar="DIR", help="rosbag2 recording with ground truth")
    source.add_argument("--table", metavar="FILE", help="a saved feature table (.npz) instead of bags")
    add_params_argument(parser)
    parser.add_argument("--model", required=True, metavar="model.npz", help="model file from 'weedseg_ros train'")
    parser.add_argument("--report", required=True, metavar="OUT", help="output directory, or a .md report path")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="use at most N frames per run")
    parser.add_argument("--unknown-below", type=float, default=0.0, metavar="P",
                        help="predictions less confident than P become UNKNOWN")
    parser.add_argument("--plants", action="store_true",
                        help="also score the plant mapper's plants and weed targets against a simulated recording's "
                             "plants (runs the graph over every --bag; tools/plants.py)")
    parser.add_argument("--oracle-labels", action="store_true",
                        help="with --plants: also score a plant map fed the ground-truth labels (gt_label) in place "
                             "of the classifier's, the bound of the map's geometry, and one map per true plant fed its "
                             "own returns, the bound of measuring plants from their returns (same run)")


def run(args: argparse.Namespace) -> int:
    """Evaluate and write the report; prints the headline metrics."""
    from weedseg_ros.core.features import feature_config_from_dict
    from weedseg_ros.core.model_file import load_model
    from weedseg_ros.tools.train import load_table

    model = load_model(args.model)
    config = feature_config_from_dict(model.feature_config) if model.feature_config else None
    if config is None and not args.table:
        raise ConfigError(f"model {args.model} records no feature configuration: cannot compute features from bags")
    table = load_table(args, config, colour_reference=model.colour_reference)
    if args.table:
        table = table.columns(list(model.feature_names))
    report = Path(args.report)
    out_dir, name = (report.parent, report.name) if report.suffix == ".md" else (report, "report.md")
    result = evaluate_table(model, table, out_dir, report_name=name, unknown_below=args.unknown_below)
    m = result["metrics"]
    print(f"accuracy {m['accuracy']:.4f}  MCC {m['mcc']:.4f}  crop->weed {_fmt(m['crop_to_weed_rate'])}  "
          f"report {out_dir / name}")
    if (args.plants or args.oracle_labels) and args.bag:
        write_plant_report(args, model, out_dir)
    return 0


def write_plant_report(args: argparse.Namespace, model: Any, out_dir: Path) -> dict[str, Any]:
    """Plant-level scores of every ``--bag`` (``plants.md``, ``plant_metrics.json``: bag -> label source ->
    figures; a top view with targets), of the classifier's labels and, with ``--oracle-labels``, the truth's and
    the truth's plant by plant (``tools.plants.InstanceMaps``)."""
    from weedseg_ros.tools.export_map import plot_map
    from weedseg_ros.tools.plants import map_drives, missed_summary, plant_table, score_plants, simulated_truth

    sources = ("classifier", "truth", "instances") if args.oracle_labels else ("classifier",)
    titles = {"classifier": "classifier's labels", "truth": "ground-truth labels (oracle)",
              "instances": "ground-truth labels and plants (instance oracle)"}
    results: dict[str, Any] = {}
    lines = ["# Plant-level evaluation", ""]
    for bag in args.bag:
        drives = map_drives(bag, model, param_files=args.params, namespace=args.namespace, max_frames=args.max_frames,
                            sources=sources)
        truth = simulated_truth(bag)
        results[str(bag)] = {}
        for source, drive in drives.items():
            score = score_plants(drive, truth)
            results[str(bag)][source] = score
            last, _ = drive.last_states()
            suffix = "" if source == "classifier" else f"_{source}"
            picture = plot_map(out_dir / f"plants_{Path(bag).name}{suffix}.png", drive.voxels, last,
                               drive.crop_protection_radius, title=f"{Path(bag).name}: map, plants, weed targets ({titles[source]})")
            lines += [f"## {bag}: {titles[source]}", "", f"![top view]({picture.name})", "", "| figure | value |", "|---|---|"]
            lines += [f"| {k} | {_fmt(v) if isinstance(v, float) else v} |" for k, v in score.items() if k != "table"]
            lines += [""] + plant_table(score) + [""]
            print(f"{bag} ({titles[source]}): treatable weeds found {score['treatable_weeds_found']}/"
                  f"{score['treatable_weeds']}, false strikes {score['false_strikes']}/{score['targets']}, crop plants hit "
                  f"{score['crop_plants_hit']}/{score['crop_plants']}, median error {_fmt(score['target_error_median_m'])} m, "
                  f"id switches per plant {_fmt(score['id_switches_per_plant'])}; missed: {missed_summary(score)}")
    (out_dir / "plants.md").write_text("\n".join(lines), encoding="utf-8")
    (out_dir / "plant_metrics.json").write_text(json.dumps(results, indent=2), encoding="utf-8")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros evaluate``)."""
    return console_main("weedseg_ros evaluate", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
