"""``weedseg_ros evaluate-images``: a model's pixel and plant-region figures on an annotated image folder.

    weedseg_ros evaluate-images DIR --model model.npz --report OUT [--predictions PRED_DIR] [--ids ID ...]
                                [--stride N] [--pictures N]

The split file's test ids are evaluated unless ``--ids`` is given.  ``OUT`` (a directory) gets ``report.md``,
``metrics.json``, the confusion matrix and pictures of the predictions beside the annotation.  Figures:
3-class pixel accuracy, MCC, confusion, crop -> weed; vegetation vs soil; crop vs weed over the annotated
vegetation pixels; plant regions; each also after the image-space plant-object vote (connected vegetation
components take their majority class).  ``--predictions`` writes each image's predicted labels as
``PRED_DIR/NNN_annotation.png`` in the public colour code only (crop green, weed red, soil black), so that any
scorer of the layout reads them: a pixel the model left UNKNOWN (``--unknown-below``) is written as soil /
background, and ``PRED_DIR/unknown/NNN_unknown.png`` (255 UNKNOWN, 0 otherwise) is written for each image that
has some; the report and ``metrics.json`` (``predictions``) count them.

``--at-returns`` (a folder with ``returns/``, from ``weedseg_ros export-returns``) also classifies the pixels of
the lidar returns the graph observed in each image and scores them against the returns' 3-D truth, beside the
graph's predictions of the same returns: the same frames, the same model, the same points.  The report splits
them into edge returns (within ``EDGE_PX`` px of another annotated class) and interior ones, and gives where the
pixel annotation and the 3-D truth of a return differ.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from weedseg_ros.tools.cli import console_main

__all__ = ["add_arguments", "run", "main", "evaluate_dataset"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``weedseg_ros evaluate-images``."""
    parser.add_argument("dir", metavar="DIR", help="dataset folder (images/, annotations/, optional split)")
    parser.add_argument("--model", required=True, metavar="model.npz", help="model file (train-images or train)")
    parser.add_argument("--report", required=True, metavar="OUT", help="output directory of the report")
    parser.add_argument("--predictions", default=None, metavar="PRED_DIR",
                        help="write the predicted labels as PRED_DIR/NNN_annotation.png (annotation colour code)")
    parser.add_argument("--ids", nargs="+", default=None, metavar="ID",
                        help="evaluate these images (default: the split file's test ids, else all)")
    parser.add_argument("--stride", type=int, default=1, metavar="N",
                        help="classify every N-th pixel of every N-th row; its label stands for its N x N block")
    parser.add_argument("--pictures", type=int, default=6, metavar="N", help="prediction pictures in the report")
    parser.add_argument("--unknown-below", type=float, default=0.0, metavar="P",
                        help="predictions less confident than P become UNKNOWN (in --predictions: background, "
                             "listed in PRED_DIR/unknown/)")
    parser.add_argument("--region-vote-predictions", action="store_true",
                        help="--predictions writes the labels after the plant-object vote")
    parser.add_argument("--at-returns", action="store_true",
                        help="also score the pixels of the lidar returns in DIR/returns/ (weedseg_ros export-returns) "
                             "against their 3-D truth, beside the graph's predictions of them")


def _side_by_side(rgb: np.ndarray, *codes: np.ndarray) -> np.ndarray:
    from weedseg_ros.core.image_dataset import encode_annotation

    gap = np.full((rgb.shape[0], 4, 3), 255, np.uint8)
    parts = [rgb]
    for labels in codes:
        parts += [gap, encode_annotation(labels)]
    return np.hstack(parts)


_RETURN_COLUMNS = (("image_tools", "image tools"), ("graph", "graph"), ("image_tools_edge", "image tools, edge"),
                   ("graph_edge", "graph, edge"), ("image_tools_interior", "image tools, interior"),
                   ("graph_interior", "graph, interior"), ("annotation", "pixel annotation"),
                   ("image_tools_vs_annotation", "image tools (truth: pixel annotation)"))


def _returns_markdown(at: dict[str, Any], pixels: dict[str, Any]) -> list[str]:
    """The report's section on the lidar returns (``results["at_returns"]``) beside all pixels."""
    from weedseg_ros.tools.evaluate import _fmt

    if not at.get("returns"):
        return ["## At the lidar returns", "", "No return falls into the evaluated images."]
    columns = [(key, label) for key, label in _RETURN_COLUMNS if at.get(key)]
    lines = ["## At the lidar returns (truth: the 3-D return's class)", "",
             f"{at['returns']} returns; {_fmt(at['edge_share'])} within {at['edge_px']} px of another annotated class "
             f"(edge); {_fmt(at['on_unlabelled_pixels'])} on unlabelled pixels; the image tools and the graph call "
             f"{_fmt(at['labels_equal_graph'])} of them the same.  'pixel annotation' scores the annotation of each "
             "return's pixel as a prediction of its 3-D class; the last two columns take the annotation as the truth.",
             "",
             "| figure | " + " | ".join(label for _, label in columns) + " | image tools, all pixels (annotation) |",
             "|---|" + "---|" * (len(columns) + 1)]
    for key, label in (("n_evaluated", "returns scored"), ("accuracy", "3-class accuracy"),
                       ("vegetation_soil_accuracy", "vegetation / soil"), ("crop_weed_accuracy", "crop vs weed"),
                       ("crop_to_weed_rate", "crop -> weed"), ("weed_to_crop_rate", "weed -> crop"),
                       ("all_weed_baseline", "all-weed baseline")):
        values = [_fmt(at[name][key]) for name, _ in columns]
        lines.append(f"| {label} | " + " | ".join(values) + f" | {_fmt(pixels[key])} |")
    return lines


def evaluate_dataset(args: argparse.Namespace) -> dict[str, Any]:
    """Predict the selected images, write the report (and predictions); return the metrics."""
    from weedseg_ros.core.features import FeatureExtractor, feature_config_from_dict
    from weedseg_ros.core.image_dataset import ImageDataset, component_vote_image, encode_prediction, write_gray, write_rgb
    from weedseg_ros.core.model_file import check_features, load_model
    from weedseg_ros.errors import ConfigError, TrainingDataError
    from weedseg_ros.tools.evaluate import _fmt, confusion_markdown
    from weedseg_ros.tools.metrics import classification_metrics
    from weedseg_ros.tools.plots import plot_confusion_matrix
    from weedseg_ros.tools.images import (predict_at_returns, predict_image, region_metrics, returns_metrics,
                                          vegetation_metrics)

    model = load_model(args.model)
    if not model.feature_config:
        raise ConfigError(f"model {args.model} records no feature configuration")
    config = feature_config_from_dict(model.feature_config)
    if "range" in config.resolved_groups:
        raise ConfigError(f"model {args.model} uses range features: images have none (train it on colour and texture)")
    extractor = FeatureExtractor(config, model.colour_reference)
    check_features(model, extractor.feature_names, feature_config=config)
    dataset = ImageDataset.open(args.dir)
    ids = dataset.select("test", args.ids)
    out = Path(args.report)
    out.mkdir(parents=True, exist_ok=True)
    truths, raw, voted, costs, pictures, at_returns = [], [], [], [], [], []
    unknown_pixels: dict[str, int] = {}  # per image written with --predictions
    for image_id in ids:
        rgb, truth = dataset.sample(image_id)
        if args.at_returns:
            returns = dataset.returns(image_id)
            if returns is None:
                raise TrainingDataError(f"--at-returns: {args.dir} has no returns/{image_id}_returns.npz "
                                        "(write them with weedseg_ros export-returns)")
            at_returns.append(predict_at_returns(model, extractor, rgb, truth, returns, args.unknown_below))
        labels, confidence, seconds = predict_image(model, extractor, rgb, args.stride, args.unknown_below)
        smoothed, _ = component_vote_image(labels, confidence)
        truths.append(truth)
        raw.append(labels)
        voted.append(smoothed)
        costs.append(seconds)
        print(f"{image_id}: features {seconds['features']:.3f} s, SVM {seconds['classifier']:.3f} s "
              f"({labels.size // (args.stride * args.stride)} pixels)")
        if args.predictions:
            rgb_code, unknown = encode_prediction(smoothed if args.region_vote_predictions else labels)
            write_rgb(Path(args.predictions) / f"{image_id}_annotation.png", rgb_code)
            if unknown.any():
                write_gray(Path(args.predictions) / "unknown" / f"{image_id}_unknown.png", np.where(unknown, 255, 0))
                unknown_pixels[image_id] = int(unknown.sum())
        if len(pictures) < args.pictures:
            name = f"prediction_{image_id}.png"
            write_rgb(out / name, _side_by_side(rgb, truth, labels, smoothed))
            pictures.append(name)
    truth_all = np.concatenate([t.reshape(-1) for t in truths])
    results: dict[str, Any] = {"images": list(ids), "stride": args.stride}
    for name, predicted in (("pixels", raw), ("pixels_region_vote", voted)):
        flat = np.concatenate([p.reshape(-1) for p in predicted])
        results[name] = {**classification_metrics(truth_all, flat), **vegetation_metrics(truth_all, flat)}
    if args.at_returns:
        results["at_returns"] = returns_metrics(at_returns)
    if args.predictions:
        results["predictions"] = {"dir": str(args.predictions), "unknown_written_as": "soil",
                                  "unknown_pixels": int(sum(unknown_pixels.values())), "unknown_by_image": unknown_pixels}
    results["regions"] = region_metrics(truths, raw)
    results["regions_region_vote"] = region_metrics(truths, voted)
    pixels = sum(t.size for t in truths) / max(len(truths), 1)
    results["seconds_per_image"] = {k: float(np.mean([c[k] for c in costs])) for k in ("features", "classifier")}
    results["megapixels_per_image"] = pixels / 1e6
    confusion = plot_confusion_matrix(results["pixels"], out / "confusion_matrix.png")
    summary = model.metadata.get("training", {})
    chosen = summary.get("image_training", {})
    lines = [f"# Evaluation of {args.model} on {args.dir}", "",
             f"{len(ids)} images, every {args.stride}. pixel classified; normalisation "
             f"{chosen.get('normalisation', 'n/a')}, window {chosen.get('window_px', 'n/a')} px.", "",
             "| figure | pixels | after the region vote |", "|---|---|---|"]
    for key, label in (("accuracy", "3-class accuracy"), ("mcc", "MCC"), ("vegetation_soil_accuracy", "vegetation / soil"),
                       ("crop_weed_accuracy", "crop vs weed (annotated vegetation)"), ("all_weed_baseline", "all-weed baseline"),
                       ("crop_to_weed_rate", "crop -> weed"), ("weed_to_crop_rate", "weed -> crop")):
        lines.append(f"| {label} | {_fmt(results['pixels'][key])} | {_fmt(results['pixels_region_vote'][key])} |")
    lines += ["", "| plant regions | raw | after the region vote |", "|---|---|---|"]
    for key in ("crop_regions", "weed_regions", "region_accuracy", "crop_regions_called_weed",
                "weed_regions_called_crop", "regions_called_soil"):
        lines.append(f"| {key.replace('_', ' ')} | {_fmt(results['regions'][key])} | "
                     f"{_fmt(results['regions_region_vote'][key])} |")
    if args.predictions:
        written = results["predictions"]
        lines += ["", f"Predictions in {written['dir']} (public colour code): {written['unknown_pixels']} UNKNOWN pixels "
                  f"in {len(written['unknown_by_image'])} images written as soil / background, their masks in "
                  f"{written['dir']}/unknown/."]
    if args.at_returns:
        lines += [""] + _returns_markdown(results["at_returns"], results["pixels"])
    cost = results["seconds_per_image"]
    lines += ["", f"Cost per image ({results['megapixels_per_image']:.2f} MP): features {cost['features']:.3f} s, "
              f"SVM {cost['classifier']:.3f} s.", "", "## Confusion (pixels)", ""] + confusion_markdown(results["pixels"])
    lines += ["", f"![confusion matrix]({confusion.name})", "",
              "## Predictions (image | annotation | prediction | after the region vote)", ""]
    lines += [f"![{name}]({name})" for name in pictures]
    (out / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    (out / "metrics.json").write_text(json.dumps(results, indent=2, default=lambda v: None), encoding="utf-8")
    return results


def run(args: argparse.Namespace) -> int:
    """Evaluate and print the headline figures."""
    from weedseg_ros.tools.evaluate import _fmt

    results = evaluate_dataset(args)
    for name in ("pixels", "pixels_region_vote"):
        m = results[name]
        print(f"{name}: accuracy {_fmt(m['accuracy'])}  vegetation/soil {_fmt(m['vegetation_soil_accuracy'])}  "
              f"crop vs weed {_fmt(m['crop_weed_accuracy'])}  crop->weed {_fmt(m['crop_to_weed_rate'])}")
    at = results.get("at_returns")
    if at and at.get("returns"):
        for name in ("image_tools", "graph"):
            if m := at.get(name):
                print(f"at the returns, {name}: accuracy {_fmt(m['accuracy'])}  crop vs weed {_fmt(m['crop_weed_accuracy'])}"
                      f"  crop->weed {_fmt(m['crop_to_weed_rate'])}  ({m['n_evaluated']} returns)")
        print(f"at the returns: same label as the graph {_fmt(at['labels_equal_graph'])}, edge share {_fmt(at['edge_share'])}")
    cost = results["seconds_per_image"]
    print(f"per image: features {cost['features']:.3f} s, SVM {cost['classifier']:.3f} s; report {args.report}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros evaluate-images``)."""
    return console_main("weedseg_ros evaluate-images", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
