"""``weedseg_ros train``: train an SVM / GMM / K-means model from recordings and write the safe model file.

    weedseg_ros train --bag DIR [--bag DIR ...] --labels gt|auto|FILE --model svm|gmm|kmeans
                      --features range,canopy,colour,gray,laws,lbp,blob --out model.npz [--max-points N] [--cv K]
                      [--grid "C=1,10,100;gamma_factor=0.3,1,3"] [--random-state S] [--max-frames N]

The bags are turned into a feature table by the offline runner (``weedseg_ros.tools.runner.
load_feature_table``, imported only when needed); ``--table FILE.npz`` trains on a table saved before
(``FeatureTable.save``) instead.  ``--labels auto`` uses paper 001's GMM / K-means agreement labels (plant vs
soil); ``FILE`` is a ``.npy`` of uint8 class codes, one per table row.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from weedseg_ros.core.config import replace
from weedseg_ros.core.features import FeatureConfig
from weedseg_ros.errors import ConfigError
from weedseg_ros.tools.cli import add_params_argument, console_main, parse_remaps

__all__ = ["add_arguments", "run", "main", "load_table"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``weedseg_ros train``."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--bag", action="append", metavar="DIR", help="rosbag2 recording (repeatable)")
    source.add_argument("--table", metavar="FILE", help="a saved feature table (.npz) instead of bags")
    add_params_argument(parser)
    parser.add_argument("--labels", default="gt", metavar="gt|auto|FILE",
                        help="ground truth of the recording, paper-001 automatic labels, or a .npy of class codes")
    parser.add_argument("--model", default="svm", choices=("svm", "gmm", "kmeans"), help="classifier kind")
    parser.add_argument("--features", default=",".join(FeatureConfig().groups), metavar="GROUPS",
                        help="comma-separated groups: range, canopy, colour, texture or gray, hog, fourier, laws, lbp, blob")
    parser.add_argument("--out", required=True, metavar="model.npz", help="model file to write")
    parser.add_argument("--max-points", type=int, default=20000, metavar="N",
                        help="stratified subsample of the training points (default 20000)")
    parser.add_argument("--cv", type=int, default=3, metavar="K", help="cross-validation folds of the SVM grid search")
    parser.add_argument("--cv-block", type=float, default=1.0, metavar="M",
                        help="the folds hold whole blocks of M metres along the track (a lidar point is in ~10 "
                             "consecutive clouds, a plant in many points: row-wise folds would be optimistic)")
    parser.add_argument("--grid", default=None, metavar="SPEC",
                        help='SVM grid, e.g. "C=1,10,100;gamma_factor=0.3,1,3" (gamma = factor / n_features)')
    parser.add_argument("--random-state", type=int, default=0, metavar="S", help="seed for subsampling and fits")
    parser.add_argument("--max-frames", type=int, default=None, metavar="N", help="use at most N frames per run")
    parser.add_argument("--jobs", type=int, default=None, metavar="N", help="parallel grid-search fits (-1 = all cores)")
    parser.add_argument("--class-weight", default="balanced", metavar="SPEC",
                        help='SVM class weights: "balanced" or e.g. "soil=1,crop=5,weed=1" (costlier crop errors)')
    parser.add_argument("--classes", default="soil,crop,weed", metavar="NAMES",
                        help='the classes to train: "soil,crop,weed" (default) or "soil,crop,weed,unknown" when the '
                             "labels mark withered foliage, straw or debris as unknown: the model then calls it so "
                             "instead of the nearest plant class")
    parser.add_argument("--window-mm", type=float, default=None, metavar="MM",
                        help="texture windows of MM on the ground instead of 15 px: the pixel size from --camera-height "
                             "and the focal length (--focal-length, else the first --bag's CameraInfo)")
    parser.add_argument("--camera-height", type=float, default=None, metavar="M",
                        help="distance from the camera to the ground along its optical axis [m] (with --window-mm)")
    parser.add_argument("--focal-length", type=float, default=None, metavar="PX",
                        help="focal length [px] (with --window-mm; default: the recording's CameraInfo)")


def _feature_config(groups_text: str) -> FeatureConfig:
    groups = tuple(g.strip() for g in groups_text.split(",") if g.strip())
    return FeatureConfig(groups=groups)


def ground_window(args: argparse.Namespace) -> tuple[int, str] | None:
    """``(window [px], how)`` for ``--window-mm`` (None without it): ``--window-mm`` on the ground at the pixel size
    of ``--camera-height`` and ``--focal-length`` or, without it, the first recording's CameraInfo."""
    if args.window_mm is None:
        return None
    from weedseg_ros.tools.images import ground_pixel_mm, windows_from_mm

    if args.camera_height is None:
        raise ConfigError("--window-mm needs --camera-height (the camera's distance to the ground along its axis)")
    if not args.bag:
        raise ConfigError("--window-mm sets the windows the features of --bag recordings are computed with "
                          "(a --table's are computed already)")
    focal = args.focal_length
    if focal is None:
        from weedseg_ros.tools.runner import recording_focal_length

        focal = recording_focal_length(args.bag[0], namespace=args.namespace, remap=parse_remaps(args.remap))
    pixel_mm = ground_pixel_mm(args.camera_height, focal)
    window = windows_from_mm((args.window_mm,), pixel_mm)[0]
    return window, f"{args.window_mm:g} mm at {pixel_mm:.2f} mm/px ({args.camera_height:g} m, f {focal:.1f} px)"


def load_table(args: argparse.Namespace, config: FeatureConfig | None, colour_reference=None):
    """The feature table for ``args``: a saved table, or the bags through the offline runner."""
    from weedseg_ros.tools.training import FeatureTable

    if getattr(args, "table", None):
        table = FeatureTable.load(args.table)
        if config is not None:
            wanted = [n for n in table.group_names(config.resolved_groups)]
            if not wanted:
                raise ConfigError(f"table {args.table} has no features of groups {list(config.resolved_groups)}")
            table = table.columns(wanted)
        return table
    try:
        from weedseg_ros.tools.runner import load_feature_table
    except ImportError as err:
        raise ConfigError(f"reading bags needs weedseg_ros.tools.runner.load_feature_table ({err})") from err
    return load_feature_table(list(args.bag), config, colour_reference=colour_reference, max_frames=args.max_frames,
                              random_state=getattr(args, "random_state", 0), param_files=getattr(args, "params", None),
                              namespace=getattr(args, "namespace", "/"), remap=parse_remaps(getattr(args, "remap", [])))


def run(args: argparse.Namespace) -> int:
    """Train and save; prints a one-screen summary.  Returns 0 on success."""
    from weedseg_ros.core.model_file import save_model
    from weedseg_ros.tools.training import parse_class_weight, parse_classes, parse_grid, resolve_labels, train_model

    config = _feature_config(args.features)
    window = ground_window(args)
    if window is not None:
        from weedseg_ros.tools.images import with_window

        config = with_window(config, window[0])
        print(f"texture windows {window[0]} px: {window[1]}")
    if args.max_points is not None and args.max_points < 10:
        raise ConfigError(f"--max-points {args.max_points} is too small")
    grid = parse_grid(args.grid)
    table = load_table(args, config)
    labels = resolve_labels(table, args.labels, args.random_state)
    feature_config = table.feature_config or config
    if table.feature_config is not None and tuple(table.feature_config.groups) != config.groups:
        feature_config = replace(table.feature_config, groups=config.groups)
    model = train_model(
        table, labels, args.model, grid=grid, cv=args.cv, random_state=args.random_state,
        max_points=args.max_points, label_source=args.labels, feature_config=feature_config, n_jobs=args.jobs,
        class_weight=parse_class_weight(args.class_weight), cv_block=args.cv_block, classes=parse_classes(args.classes),
    )
    if window is not None:
        model.metadata["training"]["texture_window"] = {"window_px": window[0], "from": window[1]}
    path = save_model(args.out, model)
    summary = model.metadata["training"]
    shown = {k: summary[k] for k in ("kind", "n_train", "class_counts", "best_params", "grid", "best_on_edge",
                                     "cv_score", "cv_grouping", "support_vector_fraction", "training_accuracy",
                                     "texture_window")
             if k in summary}
    print(f"wrote {path} ({len(model.feature_names)} features)")
    print(json.dumps(shown, indent=2))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros train``)."""
    return console_main("weedseg_ros train", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
