"""The simulator's camera frames and label masks as an annotated image folder (``core.image_dataset`` layout).

Frame ``k`` becomes ``images/kkkk_image.png`` (the image as the node graph receives it from a recording of the
same drive: the camera's Bayer mosaic demosaiced, or its JPEG / PNG decoded; ``delivered=False``: the render),
``annotations/kkkk_annotation.png`` (the colour code; pixels that see nothing are white: no label) and
``masks/kkkk_mask.png``; ``camera.yaml`` holds the focal length and the median distance from the camera to
what it sees (its "height" for the pixel size on the ground); ``train_test_split.yaml`` puts the first ``train_share`` of the exported frames in
``train`` and the rest in ``test`` (consecutive frames overlap: a split in time keeps them apart).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from weedseg_ros.core.image_dataset import CAMERA_FILE, SPLIT_FILE, write_sample
from weedseg_ros.errors import ConfigError
from weedseg_ros.sim.config import SimConfig
from weedseg_ros.sim.render import camera_model
from weedseg_ros.sim.simulator import Simulator

__all__ = ["export_image_dataset"]


def export_image_dataset(config: SimConfig, out: str | os.PathLike, *, every: int = 1,
                         train_share: float = 0.5, delivered: bool = True) -> list[str]:
    """Render every ``every``-th camera frame of ``config`` into ``out``; return the ids written."""
    if every < 1 or not 0.0 <= train_share <= 1.0:
        raise ConfigError(f"every={every} must be >= 1 and train_share={train_share} in [0, 1]")
    out = Path(out)
    simulator = Simulator(config)
    if delivered:
        from weedseg_ros.sim.recording import camera_delivery  # noqa: PLC0415 - ROS messages only here

        deliver = camera_delivery(simulator)
    else:
        deliver = np.asarray
    ids, distances = [], []
    for index in range(0, simulator.camera_count, every):
        frame = simulator.camera_frame(index).image
        image_id = f"{index:04d}"
        write_sample(out, image_id, deliver(frame.rgb), frame.label)
        ids.append(image_id)
        seen = frame.depth[np.isfinite(frame.depth)]
        if seen.size:
            distances.append(float(np.median(seen)))
    focal = float(camera_model(config.camera).K[0, 0])
    if distances:
        (out / CAMERA_FILE).write_text(f"camera_height_m: {float(np.median(distances)):.4f}\n"
                                       f"focal_length_px: {focal:.2f}\n", encoding="utf-8")
    n_train = int(np.floor(len(ids) * train_share + 0.5))
    lines = ["train: [" + ", ".join(f"'{i}'" for i in ids[:n_train]) + "]",
             "test: [" + ", ".join(f"'{i}'" for i in ids[n_train:]) + "]"]
    (out / SPLIT_FILE).write_text("\n".join(lines) + "\n", encoding="utf-8")
    return ids
