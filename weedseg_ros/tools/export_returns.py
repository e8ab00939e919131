"""``weedseg_ros export-returns``: a simulated recording's camera frames as an annotated image folder with, per
frame, the lidar returns the graph observed in it (``returns/NNNN_returns.npz``, see ``core.image_dataset``).

    weedseg_ros export-returns --bag BAG DIR --model model.npz [--params FILE ...] [--every N] [--returns-only]

The recording goes through the graph's stages (``tools.runner``) with the model's feature settings; each
coloured frame whose image is camera frame ``k`` (its position among the recording's ``/sim/label_image``
messages, the ids of ``weedseg_ros simulate --export-images``) with ``k % N == 0`` gives:

* ``returns/kkkk_returns.npz`` -- pixel ``u, v`` and ``gt_label`` of every visible return the feature
  extractor observed in that image (the points ``weedseg_ros evaluate`` scores), and ``graph_label`` /
  ``graph_confidence``: the model's prediction of each from the graph's features, as ``evaluate`` predicts it;
* unless ``--returns-only``: ``images/kkkk_image.png`` (the image the graph coloured with, as decoded from the
  recording), ``annotations/`` and ``masks/`` from the recorded label image, ``train_test_split.yaml`` (every
  frame in ``test``).  ``--returns-only`` adds the returns to an existing folder of the same drive (e.g. the
  simulator's own export) and skips the frames it does not hold.

``weedseg_ros evaluate-images DIR --model model.npz --at-returns`` then scores the image tools at the returns'
pixels beside the graph's figures on the same returns.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from weedseg_ros.graph import absolute
from weedseg_ros.tools.cli import add_params_argument, console_main

__all__ = ["add_arguments", "run", "main", "export_returns"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``weedseg_ros export-returns``."""
    parser.add_argument("--bag", required=True, metavar="BAG",
                        help=f"simulated rosbag2 recording (with {absolute('label_image')})")
    parser.add_argument("dir", metavar="DIR", help="image folder to write (or, with --returns-only, to add the returns to)")
    parser.add_argument("--model", required=True, metavar="model.npz",
                        help="model whose feature settings the graph uses and whose predictions are stored")
    add_params_argument(parser)
    parser.add_argument("--every", type=int, default=1, metavar="N", help="export camera frames k with k %% N == 0")
    parser.add_argument("--returns-only", action="store_true",
                        help="write only returns/ into an existing image folder of the same drive")


def export_returns(bag: str | Path, out: str | Path, model_path: str | Path, *, every: int = 1,
                   returns_only: bool = False, param_files: Sequence[str | Path] | None = None, namespace: str = "/",
                   remap: dict[str, str] | None = None) -> dict[str, Any]:
    """Run the graph over ``bag`` and write the folder (see the module doc); returns what was written."""
    from weedseg_ros.core.features import feature_config_from_dict, features_from_cloud
    from weedseg_ros.core.image_dataset import ImageDataset, write_returns, write_sample
    from weedseg_ros.core.model_file import load_model
    from weedseg_ros.errors import ConfigError, TrainingDataError
    from weedseg_ros.tools.gt_checks import label_images
    from weedseg_ros.tools.runner import frame_rows, run_recording

    if every < 1:
        raise ConfigError(f"--every {every} must be >= 1")
    model = load_model(model_path)
    if not model.feature_config:
        raise ConfigError(f"model {model_path} records no feature configuration")
    config = feature_config_from_dict(model.feature_config)
    out = Path(out)
    held = set(ImageDataset.open(out).ids) if returns_only else None
    masks = label_images(bag)
    index_of = {stamp: k for k, stamp in enumerate(sorted(masks))}
    written: dict[str, int] = {}
    rng = np.random.default_rng(0)
    for result in run_recording(bag, param_files=param_files, namespace=namespace, remap=remap, feature_config=config,
                                colour_reference=model.colour_reference):
        k = index_of.get(result.coloured.image_stamp_ns)
        image_id = None if k is None else f"{k:04d}"
        if k is None or k % every or image_id in written or (held is not None and image_id not in held):
            continue
        cloud = result.features.reshape(-1)
        if "gt_label" not in (cloud.dtype.names or ()):
            raise TrainingDataError(f"{bag}: the returns carry no gt_label (not a simulated recording)")
        selected = cloud[frame_rows(result, None, rng)]
        labels, confidence = model.classifier.predict(features_from_cloud(selected, model.feature_names))
        write_returns(out, image_id, u=selected["u"], v=selected["v"], gt_label=selected["gt_label"],
                      graph_label=labels, graph_confidence=confidence)
        if not returns_only:
            write_sample(out, image_id, result.coloured.rgb_image, masks[result.coloured.image_stamp_ns])
        written[image_id] = int(selected.shape[0])
    if not written:
        raise TrainingDataError(f"the graph coloured no exported frame of {bag}")
    if not returns_only:
        ids = sorted(written)
        (out / "train_test_split.yaml").write_text("train: []\ntest: [" + ", ".join(f"'{i}'" for i in ids) + "]\n",
                                                   encoding="utf-8")
    return {"frames": len(written), "returns": sum(written.values()), "ids": sorted(written)}


def run(args: argparse.Namespace) -> int:
    from weedseg_ros.tools.cli import parse_remaps

    summary = export_returns(args.bag, args.dir, args.model, every=args.every, returns_only=args.returns_only,
                             param_files=args.params, namespace=args.namespace, remap=parse_remaps(args.remap))
    print(f"wrote the returns of {summary['frames']} frames ({summary['returns']} returns) to {args.dir}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros export-returns``)."""
    return console_main("weedseg_ros export-returns", __doc__.split("\n\n")[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
