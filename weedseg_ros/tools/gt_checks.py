"""Checks against a simulated recording's ground truth (the ``gt_label`` point field, ``/sim/label_image``).

Only the evaluation tools use these: nothing on the robot reads ground truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from weedseg_ros.core.labels import NO_LABEL
from weedseg_ros.errors import BagError

__all__ = ["LABEL_IMAGE_TOPIC", "label_images", "colour_agreement"]

LABEL_IMAGE_TOPIC = "/sim/label_image"


def label_images(bag_dir: str | Path) -> dict[int, np.ndarray]:
    """The simulator's per-image class masks (mono8) by image stamp."""
    from weedseg_ros.bag import BagReader
    from weedseg_ros.msgs.image import image_to_array
    from weedseg_ros.msgs.time import stamp_to_ns

    masks = {}
    with BagReader(bag_dir) as reader:
        if LABEL_IMAGE_TOPIC not in reader.topics:
            raise BagError(f"{bag_dir} has no {LABEL_IMAGE_TOPIC}: not a simulated recording")
        for message in reader.messages([LABEL_IMAGE_TOPIC]):
            msg = reader.decode(message)
            masks[stamp_to_ns(msg.header.stamp)] = np.array(image_to_array(msg), copy=True)
    return masks


def colour_agreement(cloud: np.ndarray, label_mask: np.ndarray) -> tuple[int, int]:
    """(points checked, points whose colour came from their own class): ``gt_label`` vs the mask at (u, v).

    A coloured point took its colour from the pixel it projects to; if that pixel shows another class (an
    occluder, a mismatched image), the point carries the wrong object's colour.  Points without a pixel
    (``visible`` 0) or without ground truth are not checked.
    """
    flat = cloud.reshape(-1)
    names = flat.dtype.names or ()
    rows = np.ones(flat.shape[0], bool) if "visible" not in names else np.asarray(flat["visible"]) != 0
    u = np.asarray(flat["u"], np.float64)
    v = np.asarray(flat["v"], np.float64)
    gt = np.asarray(flat["gt_label"])
    height, width = label_mask.shape[:2]
    cols = np.floor(u + 0.5)
    lines = np.floor(v + 0.5)
    rows &= np.isfinite(u) & np.isfinite(v) & (gt != NO_LABEL)
    rows &= (cols >= 0) & (cols < width) & (lines >= 0) & (lines < height)
    index = np.flatnonzero(rows)
    seen = label_mask[lines[index].astype(np.int64), cols[index].astype(np.int64)]
    return int(index.size), int(np.count_nonzero(seen == gt[index]))


def agreement_over_frames(frames: Mapping[int, np.ndarray], image_stamps: Mapping[int, int],
                          masks: Mapping[int, np.ndarray]) -> float:
    """Fraction of checked points over many coloured clouds (cloud stamp -> cloud, cloud stamp -> image stamp)."""
    checked = correct = 0
    for stamp, cloud in frames.items():
        mask = masks.get(image_stamps[stamp])
        if mask is None:
            continue
        n, ok = colour_agreement(cloud, mask)
        checked += n
        correct += ok
    return correct / checked if checked else float("nan")
