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

from weedseg_ros.errors import ConfigError
from weedseg_ros.tools.cli import add_params_argument, console_main
from weedseg_ros.tools.metrics import classification_metrics, welch_t_tests
from weedseg_ros.tools.plots import plot_confusion_matrix, plot_feature_boxplots, plot_top_view

__all__ = [
    "write_report",
    "evaluate_table",
    "add_arguments",
    "run",
    "main",
]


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
    from weedseg_ros.tools.plots import plot_map
    from weedseg_ros.tools.plants import (map_drives, missed_summary, plant_table, score_plants, simulated_truth,
                                          targets_summary)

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
            print(f"{bag} ({titles[source]}): {targets_summary(score)}, median error {_fmt(score['target_error_median_m'])} m, "
                  f"id switches per plant {_fmt(score['id_switches_per_plant'])}; missed: {missed_summary(score)}")
    (out_dir / "plants.md").write_text("\n".join(lines), encoding="utf-8")
    (out_dir / "plant_metrics.json").write_text(json.dumps(results, indent=2), encoding="utf-8")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros evaluate``)."""
    return console_main("weedseg_ros evaluate", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
