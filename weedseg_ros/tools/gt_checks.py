"""Checks against a simulated recording's ground truth (the ``gt_label`` point field, ``/sim/label_image``).

Only the evaluation tools use these: nothing on the robot reads ground truth.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from weedseg_ros.core.cloud import visible_mask
from weedseg_ros.core.labels import NO_LABEL
from weedseg_ros.errors import BagError

__all__ = ["LABEL_IMAGE_TOPIC", "TRUE_POSE_TOPIC", "label_images", "colour_agreement", "class_agreement",
           "run_with_true_pose"]

LABEL_IMAGE_TOPIC = "/sim/label_image"
TRUE_POSE_TOPIC = "/sim/true_pose"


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
    cols, lines, inside, gt = _labelled_pixels(cloud, label_mask.shape[:2])
    index = np.flatnonzero(inside & visible_mask(cloud))
    seen = label_mask[lines[index], cols[index]]
    return int(index.size), int(np.count_nonzero(seen == gt[index]))


def _labelled_pixels(cloud: np.ndarray, image_shape: tuple[int, int]) -> tuple[np.ndarray, ...]:
    """Per point: pixel column, row (nearest pixel of u, v), whether it is inside the image with ground
    truth, and the ground-truth class."""
    flat = cloud.reshape(-1)
    u = np.asarray(flat["u"], np.float64)
    v = np.asarray(flat["v"], np.float64)
    gt = np.asarray(flat["gt_label"])
    height, width = image_shape
    cols = np.floor(u + 0.5)
    lines = np.floor(v + 0.5)
    inside = np.isfinite(u) & np.isfinite(v) & (gt != NO_LABEL)
    inside &= (cols >= 0) & (cols < width) & (lines >= 0) & (lines < height)
    cols = np.where(inside, cols, 0).astype(np.int64)
    lines = np.where(inside, lines, 0).astype(np.int64)
    return cols, lines, inside, gt


def class_agreement(cloud: np.ndarray, label_mask: np.ndarray) -> dict[int, tuple[int, int, int]]:
    """Per ground-truth class: (points with a pixel in the image, of them coloured, of those correct).

    "With a pixel" counts every point projecting into the image whether or not it was coloured (needs the
    ``visible`` flag, i.e. ``drop_invalid`` off), so ``coloured / with a pixel`` is the coverage that the
    occlusion test leaves: a colouriser that withheld colour from every hard point would score high on
    :func:`colour_agreement` alone.
    """
    cols, lines, inside, gt = _labelled_pixels(cloud, label_mask.shape[:2])
    coloured = inside & visible_mask(cloud)
    index = np.flatnonzero(coloured)
    correct = np.zeros(gt.shape[0], bool)
    correct[index] = label_mask[lines[index], cols[index]] == gt[index]
    return {int(c): (int(np.count_nonzero(inside & (gt == c))), int(np.count_nonzero(coloured & (gt == c))),
                     int(np.count_nonzero(correct & (gt == c)))) for c in np.unique(gt[inside])}


def run_with_true_pose(bag_dir: str | Path, graph):
    """Frames of an :class:`~weedseg_ros.tools.runner.OfflineGraph` fed the simulator's *true* pose (an oracle).

    For the error budget of the colourisation only: ``/sim/true_pose`` (6-DoF ``T_odom_base_link``) replaces
    the wheel odometry for the integration and colourisation stages, and the pose stage is bypassed -- each
    scan is range-smoothed as the pose stage does and goes to base_link through the lidar calibration alone,
    with an identity ground correction -- so every
    point is placed with the true pose at its own time and the camera with the true pose at the image stamp.
    What is left wrong then comes from the sensors (range noise, parallax) and the colouriser itself.
    """
    from weedseg_ros.bag import BagReader
    from weedseg_ros.core import cloud as cloudlib
    from weedseg_ros.msgs.geometry import pose_to_matrix
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.tools.cli import in_namespace

    if graph.sensor == "linescan":
        raise BagError("run_with_true_pose supports the 3-D lidar graph only")
    T_base_lidar = graph.pose.corrector.T_base_lidar
    identity = np.eye(4)
    graph.integration.odometry.planar = graph.colourisation.odometry.planar = False  # the true pose is 6-DoF
    true_pose_topic = in_namespace(TRUE_POSE_TOPIC, graph.namespace)
    cloud_topic, info_topic = graph.topics["cloud"], graph.topics["info"]
    with BagReader(bag_dir) as reader:
        if true_pose_topic not in reader.topics:
            raise BagError(f"{bag_dir} has no {true_pose_topic}: not a simulated recording")
        for message in reader.messages([cloud_topic, graph.image_topic, info_topic, true_pose_topic]):
            msg = reader.decode(message)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if message.topic == true_pose_topic:
                T = pose_to_matrix(msg.pose)
                ready = graph.integration.add_odometry(stamp_ns, T)
                frames = graph.colourisation.add_odometry(stamp_ns, T)
                yield from graph._integrated(ready) + graph._finish(frames)
            elif message.topic == cloud_topic:
                scan = np.asarray(cloud_to_array(msg, keep_organized=True))
                flat = graph.pose.corrector.smooth_ranges(scan).reshape(-1)
                kept = flat[cloudlib.finite_mask(flat)]
                in_base = cloudlib.with_xyz(kept, cloudlib.transform_points(T_base_lidar, cloudlib.xyz(kept)))
                graph.colourisation.add_ground(stamp_ns, identity)
                yield from graph._integrated(graph.integration.add_scan(stamp_ns, in_base))
            else:
                yield from graph.feed(message.topic, msg)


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
