"""``weedseg_ros train-images``: train a model on an annotated image folder and write the safe model file.

    weedseg_ros train-images DIR --out model.npz [--ids ID ...] [--features colour,texture]
                             [--normalisation auto|none|soil_balance|soil_histogram|histogram]
                             [--windows 15,31,61 | --window-mm 30,60,120 --camera-height M --focal-length PX]

``DIR`` holds ``images/NNN_image.png`` and ``annotations/NNN_annotation.png`` (optional ``masks/``,
``train_test_split.yaml``: its train ids are used unless ``--ids`` is given).  Pixels are sampled per class
and image; the SVM's cross-validation folds hold whole images.  The colour normalisation and the texture
window are chosen by that cross-validation among the candidates given; the summary says which and why.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from weedseg_ros.core.features import FeatureConfig
from weedseg_ros.errors import ConfigError
from weedseg_ros.tools.cli import console_main
from weedseg_ros.tools.images import (
    DEFAULT_WINDOWS_MM,
    DEFAULT_WINDOWS_PX,
    NORMALISATION_CHOICES,
    ground_pixel_mm,
    ranked,
    select_settings,
    windows_from_mm,
)

__all__ = ["add_arguments", "run", "main", "candidate_windows"]


def _numbers(text: str, kind: type) -> tuple:
    try:
        return tuple(kind(v) for v in text.split(",") if v.strip())
    except ValueError as err:
        raise ConfigError(f"{text!r} is not a comma-separated list of numbers") from err


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``weedseg_ros train-images``."""
    parser.add_argument("dir", metavar="DIR", help="dataset folder (images/, annotations/, optional masks/, split)")
    parser.add_argument("--out", required=True, metavar="model.npz", help="model file to write")
    parser.add_argument("--ids", nargs="+", default=None, metavar="ID", help="train on these images (default: the "
                        "split file's train ids, else all)")
    parser.add_argument("--features", default="colour,texture", metavar="GROUPS",
                        help="comma-separated groups: colour, texture or gray, hog, fourier, laws, lbp")
    parser.add_argument("--normalisation", default="auto", choices=("auto",) + NORMALISATION_CHOICES,
                        help="colour normalisation; auto = chosen by cross-validation among all of them")
    parser.add_argument("--windows", default=None, metavar="PX,...",
                        help=f"texture windows to choose from [px, odd] (default {','.join(map(str, DEFAULT_WINDOWS_PX))}, "
                             "or from --window-mm with the camera's height and focal length)")
    parser.add_argument("--window-mm", default=None, metavar="MM,...",
                        help=f"texture windows on the ground [mm] (default {','.join(f'{v:g}' for v in DEFAULT_WINDOWS_MM)} "
                             "when the camera's height and focal length are known)")
    parser.add_argument("--camera-height", type=float, default=None, metavar="M",
                        help="camera height over the ground [m] (default: DIR/camera.yaml's camera_height_m)")
    parser.add_argument("--focal-length", type=float, default=None, metavar="PX",
                        help="focal length [px] (default: DIR/camera.yaml's focal_length_px)")
    parser.add_argument("--pixels-per-class", type=int, default=300, metavar="N",
                        help="training pixels sampled per class and image (default 300)")
    parser.add_argument("--max-points", type=int, default=20000, metavar="N", help="SVM training points (default 20000)")
    parser.add_argument("--cv", type=int, default=3, metavar="K", help="cross-validation folds (whole images)")
    parser.add_argument("--grid", default=None, metavar="SPEC",
                        help='SVM grid, e.g. "C=1,10,100;gamma_factor=0.3,1,3"; extended where the best sits on an edge')
    parser.add_argument("--class-weight", default="balanced", metavar="SPEC",
                        help='"balanced" or e.g. "soil=1,crop=5,weed=1"')
    parser.add_argument("--random-state", type=int, default=0, metavar="S", help="seed for sampling and fits")
    parser.add_argument("--jobs", type=int, default=None, metavar="N", help="parallel grid-search fits (-1 = all cores)")


def candidate_windows(args: argparse.Namespace, camera: dict[str, float] | None = None) -> tuple[tuple[int, ...], str]:
    """The texture windows to choose from [px] and where they came from: ``--windows``, else ``--window-mm``
    (default 30, 60, 120 mm) at the pixel size of ``--camera-height`` / ``--focal-length`` or of the dataset's
    ``camera`` (camera.yaml), else the default pixel sizes."""
    if args.windows:
        return _numbers(args.windows, int), "--windows"
    height = args.camera_height if args.camera_height is not None else (camera or {}).get("camera_height_m")
    focal = args.focal_length if args.focal_length is not None else (camera or {}).get("focal_length_px")
    if height is not None and focal is not None:
        pixel_mm = ground_pixel_mm(height, focal)
        mm = _numbers(args.window_mm, float) if args.window_mm else DEFAULT_WINDOWS_MM
        return windows_from_mm(mm, pixel_mm), f"{', '.join(f'{v:g}' for v in mm)} mm at {pixel_mm:.2f} mm/px"
    if args.window_mm:
        raise ConfigError("--window-mm needs --camera-height and --focal-length (or DIR/camera.yaml)")
    return DEFAULT_WINDOWS_PX, "default"


def run(args: argparse.Namespace) -> int:
    """Choose the settings, train, save; print the per-candidate figures and the summary."""
    from weedseg_ros.core.image_dataset import ImageDataset
    from weedseg_ros.core.model_file import save_model
    from weedseg_ros.tools.training import parse_class_weight, parse_grid, train_model

    groups = tuple(g.strip() for g in args.features.split(",") if g.strip())
    base = FeatureConfig(groups=groups)
    normalisations = NORMALISATION_CHOICES if args.normalisation == "auto" else (args.normalisation,)
    grid, class_weight = parse_grid(args.grid), parse_class_weight(args.class_weight)
    dataset = ImageDataset.open(args.dir)
    windows, windows_from = candidate_windows(args, dataset.camera)
    ids = dataset.select("train", args.ids)
    samples = [dataset.sample(i) for i in ids]
    print(f"training on {len(ids)} images of {args.dir}; candidates: normalisation {list(normalisations)}, "
          f"windows {list(windows)} px ({windows_from})")

    def train(table):
        return train_model(table, table.gt_label, "svm", grid=grid, cv=args.cv, random_state=args.random_state,
                           max_points=args.max_points, label_source="gt", n_jobs=args.jobs,
                           class_weight=class_weight, cv_grouping="image")

    best, tried = select_settings(samples, base, normalisations, windows, per_class=args.pixels_per_class,
                                  train=train, random_state=args.random_state, log=print)
    others = [c for c in ranked(tried) if c is not best]
    why = (f"highest cross-validated balanced accuracy ({best.cv_score:.4f}, folds of whole images) of "
           f"{len(tried)} settings" + (f"; next {others[0].normalisation}/{others[0].window} px at "
                                       f"{others[0].cv_score:.4f}" if others else ""))
    summary = dict(best.model.metadata["training"])
    summary["image_training"] = {
        "dataset": str(args.dir), "images": list(ids), "pixels_per_class_per_image": args.pixels_per_class,
        "normalisation": best.normalisation, "window_px": best.window, "windows_from": windows_from,
        "chosen_because": why, "candidates": [c.row() for c in tried],
        "feature_seconds_per_image": best.feature_seconds_per_image,
    }
    model = best.model
    path = save_model(args.out, model, metadata={"training": summary})
    shown = {k: summary[k] for k in ("n_train", "class_counts", "best_params", "grid", "grid_extensions",
                                     "best_on_edge", "cv_score", "cv_grouping", "support_vector_fraction")}
    shown.update({k: summary["image_training"][k] for k in ("normalisation", "window_px", "chosen_because")})
    print(f"wrote {path} ({len(model.feature_names)} features)")
    print(json.dumps(shown, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros train-images``)."""
    return console_main("weedseg_ros train-images", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
