"""Checks against a simulated recording's ground truth (the ``gt_label`` point field, ``/sim/label_image``,
``/sim/scan_points``).

Only the evaluation tools use these: nothing on the robot reads ground truth.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Mapping

import numpy as np

from weedseg_ros import graph as description
from weedseg_ros.core.cloud import visible_mask
from weedseg_ros.core.labels import NO_LABEL
from weedseg_ros.errors import BagError

__all__ = ["ScanGroundTruth", "label_images",
           "colour_agreement", "class_agreement", "run_with_true_pose", "ground_pose_errors"]

#: A line-scan return matches its ground-truth beam only if their ranges agree this closely (m): the two
#: topics carry the same float32 range, so a larger difference means the beam or the scan was not the one.
_RANGE_MATCH_M = 1e-3
#: A point stamp (cloud stamp - age) may lie this much before its scan's stamp (float32 age rounding).
_STAMP_SLACK_NS = 1_000_000


@dataclasses.dataclass(frozen=True)
class ScanGroundTruth:
    """The simulator's ground truth of a line-scan recording, per scan and beam.

    A LaserScan carries no labels, so the simulator writes ``/sim/scan_points`` next to every ``/scan``: the
    same stamp, one point per beam in beam order (NaN where there is no return) with ``gt_label`` and
    ``gt_instance``.  A return of the scan (a ``scan_to_cloud`` point, fields ``angle`` and ``range``) is
    looked up by its scan's stamp and its beam index ``rint((angle - angle_min) / angle_increment)``, and
    keeps the label only where the ranges agree (else NO_LABEL).

    stamps    int64 (S,) ascending scan stamps
    label     uint8 (S, B), instance uint16 (S, B), range float32 (S, B) (NaN: no return)
    angle_min, angle_increment  of the recording's ``/scan`` messages (rad)
    """

    stamps: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    range: np.ndarray
    angle_min: float
    angle_increment: float

    @classmethod
    def from_bag(cls, bag_dir: str | Path, namespace: str = "/") -> "ScanGroundTruth | None":
        """Read ``/sim/scan_points`` (and the beam geometry of ``/scan``) in ``namespace``; None if the
        recording has no ``/sim/scan_points`` (not a simulated line-scan drive)."""
        from weedseg_ros.bag.reader import BagReader
        from weedseg_ros.msgs.pointcloud2 import cloud_to_array
        from weedseg_ros.msgs.time import stamp_to_ns
        points_topic = description.absolute("scan_points", namespace)
        scan_topic = description.absolute("scan", namespace)
        with BagReader(bag_dir) as reader:
            if points_topic not in reader.topics or scan_topic not in reader.topics:
                return None
            first_scan = next((reader.decode(m) for m in reader.messages([scan_topic])), None)
            stamps, rows = [], []
            for message in reader.messages([points_topic]):
                msg = reader.decode(message)
                stamps.append(stamp_to_ns(msg.header.stamp))
                rows.append(np.array(cloud_to_array(msg), copy=True).reshape(-1))
        if first_scan is None or not rows:
            return None
        beams = max(r.shape[0] for r in rows)
        label = np.full((len(rows), beams), NO_LABEL, np.uint8)
        instance = np.zeros((len(rows), beams), np.uint16)
        ranges = np.full((len(rows), beams), np.nan, np.float32)
        for k, row in enumerate(rows):  # one row per scan, each filled whole
            n = row.shape[0]
            label[k, :n], instance[k, :n] = row["gt_label"], row["gt_instance"]
            ranges[k, :n] = np.hypot(row["x"].astype(np.float64), row["y"].astype(np.float64))
        order = np.argsort(np.asarray(stamps, np.int64), kind="stable")
        return cls(np.asarray(stamps, np.int64)[order], label[order], instance[order], ranges[order],
                   float(first_scan.angle_min), float(first_scan.angle_increment))

    def _lookup(self, scan_index: np.ndarray, angle: np.ndarray, ranges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(gt_label, gt_instance) of returns of scans ``scan_index`` (-1: none) at ``angle`` with ``ranges``."""
        beams = np.rint((np.asarray(angle, np.float64) - self.angle_min) / self.angle_increment)
        ok = (scan_index >= 0) & (beams >= 0) & (beams < self.label.shape[1])
        s, b = np.where(ok, scan_index, 0), np.where(ok, beams, 0).astype(np.int64)
        with np.errstate(invalid="ignore"):
            ok &= np.abs(self.range[s, b] - np.asarray(ranges, np.float64)) <= _RANGE_MATCH_M
        return (np.where(ok, self.label[s, b], NO_LABEL).astype(np.uint8),
                np.where(ok, self.instance[s, b], 0).astype(np.uint16))

    def attach_to_scan(self, scan: np.ndarray, stamp_ns: int) -> np.ndarray:
        """``scan`` (a ``scan_to_cloud`` cloud of the scan stamped ``stamp_ns``) with ``gt_label`` and
        ``gt_instance`` fields (NO_LABEL / 0 where the recording has no ground truth for the return)."""
        from weedseg_ros.core.cloud import with_fields

        k = int(np.searchsorted(self.stamps, stamp_ns))
        index = k if k < self.stamps.size and self.stamps[k] == stamp_ns else -1
        label, instance = self._lookup(np.full(scan.shape, index), scan["angle"], scan["range"])
        return with_fields(scan, {"gt_label": label, "gt_instance": instance})

    def labels_of_cloud(self, cloud: np.ndarray, stamp_ns: int) -> np.ndarray:
        """``gt_label`` of every point of an integrated (or classified) cloud stamped ``stamp_ns``: each point's
        scan from its ``age``: the last scan stamped before ``stamp_ns - age`` (a point's stamp lies within its
        scan's sweep, before the next scan's stamp)."""
        flat = cloud.reshape(-1)
        point_stamps = int(stamp_ns) - np.rint(np.asarray(flat["age"], np.float64) * 1e9).astype(np.int64)
        index = np.searchsorted(self.stamps, point_stamps + _STAMP_SLACK_NS, side="right") - 1
        return self._lookup(index, flat["angle"], flat["range"])[0]


def label_images(bag_dir: str | Path) -> dict[int, np.ndarray]:
    """The simulator's per-image class masks (mono8) by image stamp."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.image import image_to_array
    from weedseg_ros.msgs.time import stamp_to_ns

    masks = {}
    label_topic = description.absolute("label_image")
    with BagReader(bag_dir) as reader:
        if label_topic not in reader.topics:
            raise BagError(f"{bag_dir} has no {label_topic}: not a simulated recording")
        for message in reader.messages([label_topic]):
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
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.core import cloud as cloudlib
    from weedseg_ros.msgs.geometry import pose_to_matrix
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns
    if graph.sensor == "linescan":
        raise BagError("run_with_true_pose supports the 3-D lidar graph only")
    T_base_lidar = graph.pose.corrector.T_base_lidar
    identity = np.eye(4)
    graph.integration.odometry.planar = graph.colourisation.odometry.planar = False  # the true pose is 6-DoF
    true_pose_topic = description.absolute("true_pose", graph.namespace)
    cloud_topic, info_topic = graph.topics["lidar_points"], graph.topics["camera_info"]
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


def ground_pose_errors(bag_dir: str | Path, graph) -> np.ndarray:
    """(N, 3) error of the pose stage's roll, pitch [rad] and z [m] for every scan of a simulated recording,
    against ``/sim/true_pose`` (``T_odom_base_link``, interpolated to the scan stamp; its roll, pitch and
    height are those of base_link over the field's level ground plane).  Only the graph's pose stage runs
    (the IMU fed as the graph feeds it); scans before the first or after the last true pose are left out."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.core.transforms import rpy_from_rotation
    from weedseg_ros.msgs.geometry import pose_to_matrix
    from weedseg_ros.msgs.time import stamp_to_ns
    true_pose_topic = description.absolute("true_pose", graph.namespace)
    scan_topic = graph.topics[graph.scan_input]
    true_stamps, true_poses, estimates = [], [], []
    with BagReader(bag_dir) as reader:
        if true_pose_topic not in reader.topics:
            raise BagError(f"{bag_dir} has no {true_pose_topic}: not a simulated recording")
        topics = [t for t in (scan_topic, graph.topics["imu"], true_pose_topic) if t in reader.topics]  # IMU optional
        for message in reader.messages(topics):
            msg = reader.decode(message)
            stamp_ns = stamp_to_ns(msg.header.stamp)
            if message.topic == true_pose_topic:
                true_stamps.append(stamp_ns)
                true_poses.append(pose_to_matrix(msg.pose))
            elif message.topic == scan_topic:
                _, estimate = graph.pose.process(graph.decode_scan(scan_topic, msg, stamp_ns), stamp_ns)
                estimates.append((stamp_ns, estimate.roll, estimate.pitch, estimate.z))
            else:
                graph.feed(message.topic, msg)
    if not true_stamps or not estimates:
        raise BagError(f"{bag_dir} holds no scans or no true poses")
    order = np.argsort(true_stamps)
    t_true = np.asarray(true_stamps, np.float64)[order]
    poses = np.asarray(true_poses)[order]
    roll, pitch, _ = rpy_from_rotation(poses[:, :3, :3])
    est = np.asarray(estimates, np.float64)
    est = est[(est[:, 0] >= t_true[0]) & (est[:, 0] <= t_true[-1])]
    truth = np.column_stack([np.interp(est[:, 0], t_true, v) for v in (roll, pitch, poses[:, 2, 3])])
    return est[:, 1:] - truth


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
