"""``weedseg_ros camera-offset BAG``: the camera's time offset (the colouriser's ``camera_time_offset``) from a
recording.

A camera driver that stamps a frame when it arrives, not when it was exposed, stamps it late by the camera's
latency (tens of milliseconds for a USB camera); moving at 0.4 m/s, 40 ms put the lidar returns 1.6 cm off
the plants they hit in the image.  The offline runner colours the recording with the parameters given (the
nodes' stages); then each frame's returns are projected again into its image with the camera pose of
other exposure times -- the odometry's motion between the configured exposure and the other one -- and the
agreement between *raised* returns (higher than ``--raised`` over the levelled ground) and *vegetation*
pixels (``core.illumination.vegetation_mask``: ExG above its Otsu threshold) is measured as their
correlation (phi / MCC) over the returns the camera sees.  Plants stand out of the soil and are green: the
right exposure time lines the two up best.  The offset that does, refined by a parabola through the best
three, is printed with the parameter line for the robot's file.

The recording must be of a moving robot over plants (no motion: every offset agrees alike; bare soil:
nothing to line up), and the extrinsic calibration right: driving straight, a tilted ``camera_to_base``
moves the returns along the driving direction as a late stamp does -- a latency gives the same offset at
any speed, a calibration error an offset that changes with the speed.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from weedseg_ros.core.cloud import xyz
from weedseg_ros.core.colourise import Colouriser
from weedseg_ros.core.illumination import vegetation_mask
from weedseg_ros.core.transforms import invert_transform
from weedseg_ros.errors import ConfigError, PoseUnavailableError, WeedsegError
from weedseg_ros.tools.cli import add_params_argument, console_main

__all__ = ["OffsetScan", "scan_offsets", "offset_grid", "doubts", "add_arguments", "run", "main"]

#: returns this high over the levelled ground count as raised (plants) [m]
RAISED_HEIGHT = 0.03
#: an agreement that changes less than this over the offsets tried tells no offset
MIN_CONTRAST = 0.002


@dataclasses.dataclass(frozen=True)
class OffsetScan:
    """The agreement of raised returns and vegetation pixels per camera time offset.

    ``offsets`` [s] are absolute values of ``camera_time_offset`` (the configured one plus the trial
    shifts), ``agreement`` their phi correlation (NaN: no return seen), ``best`` the refined offset.
    """

    offsets: np.ndarray
    agreement: np.ndarray
    configured: float
    best: float
    frames: int
    returns: int


def offset_grid(span: float, step: float) -> np.ndarray:
    """Trial shifts from ``-span`` to ``+span`` [s] in ``step``s, 0 included (ConfigError for a bad grid)."""
    if not (np.isfinite(span) and np.isfinite(step)) or step <= 0 or span < 0 or span > 0.5:
        raise ConfigError(f"offset span {span} and step {step}: need 0 <= span <= 0.5 s and step > 0")
    n = int(np.floor(span / step + 1e-9))
    if n > 200:
        raise ConfigError(f"{2 * n + 1} trial offsets: use a larger step (at most 401)")
    return np.arange(-n, n + 1) * step


class _Agreement:
    """Running sums of the phi correlation of two boolean samples."""

    def __init__(self) -> None:
        self.n = self.a = self.b = self.ab = 0

    def add(self, a: np.ndarray, b: np.ndarray) -> None:
        self.n += int(a.size)
        self.a += int(np.count_nonzero(a))
        self.b += int(np.count_nonzero(b))
        self.ab += int(np.count_nonzero(a & b))

    def phi(self) -> float:
        n, a, b, ab = self.n, self.a, self.b, self.ab
        denominator = float(a) * (n - a) * b * (n - b)
        return float((n * ab - a * b) / np.sqrt(denominator)) if denominator > 0 else float("nan")


def _refined(shifts: np.ndarray, scores: np.ndarray) -> float:
    """The shift of the highest score, moved to the vertex of the parabola through it and its neighbours."""
    k = int(np.nanargmax(scores))
    if 0 < k < shifts.size - 1 and np.all(np.isfinite(scores[k - 1:k + 2])):
        left, mid, right = scores[k - 1:k + 2]
        curvature = left - 2.0 * mid + right
        if curvature < 0:
            step = shifts[k + 1] - shifts[k]
            return float(shifts[k] + 0.5 * step * (left - right) / curvature)
    return float(shifts[k])


def scan_offsets(bag_dir: str | Path, shifts: np.ndarray, *, param_files: Sequence[str | Path] | None = None,
                 namespace: str = "/", remap: Mapping[str, str] | None = None, max_frames: int | None = None,
                 raised_height: float = RAISED_HEIGHT) -> OffsetScan:
    """Colour ``bag_dir`` with its parameters and score every frame at each of ``shifts`` [s] from the
    configured ``camera_time_offset`` (module docstring).  A frame whose shifted exposures the odometry does
    not cover (the recording's first and last moments) is left out.  :class:`WeedsegError` when no frame
    could be scored."""
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, param_files_for, run_recording

    shifts = np.asarray(shifts, np.float64)
    graph = OfflineGraph(GraphParameters.from_files(param_files_for(bag_dir, param_files), namespace=namespace),
                         extract_features=False)
    stage = graph.colourisation
    colouriser = Colouriser(dataclasses.replace(stage.colouriser.config, drop_invalid=False))
    sums = [_Agreement() for _ in shifts]
    pending: list[Any] = []
    frames = returns = 0

    def score(frame: Any) -> bool | None:
        """Score ``frame`` at every shift: True when scored, False while the odometry does not reach its latest
        shifted exposure yet, None when it never will (a gap, or before the oldest pose)."""
        exposure = stage.exposure_ns(frame.image_stamp_ns)
        newest = stage.history.newest_ns
        if newest is None or newest < exposure + int(round(shifts.max() * 1e9)):
            return False
        try:
            T_odom_base = stage.history.at(exposure)
            motions = [stage.history.at(exposure + int(round(s * 1e9))) @ invert_transform(T_odom_base) for s in shifts]
        except PoseUnavailableError:
            return None
        points = xyz(frame.cloud.reshape(-1))
        raised = points[:, 2] > raised_height
        vegetation = vegetation_mask(frame.rgb_image)
        T_odom_cam = invert_transform(frame.T_cam_odom)
        cloud = np.zeros(points.shape[0], [("x", np.float32), ("y", np.float32), ("z", np.float32)])
        cloud["x"], cloud["y"], cloud["z"] = points[:, 0], points[:, 1], points[:, 2]
        for total, motion in zip(sums, motions):
            coloured = colouriser.colourise(cloud, frame.rgb_image, frame.camera, invert_transform(motion @ T_odom_cam))
            seen = coloured["visible"] != 0
            col = np.clip(np.floor(coloured["u"][seen] + 0.5).astype(np.int64), 0, vegetation.shape[1] - 1)
            row = np.clip(np.floor(coloured["v"][seen] + 0.5).astype(np.int64), 0, vegetation.shape[0] - 1)
            total.add(raised[seen], vegetation[row, col])
        return True

    for result in run_recording(bag_dir, graph=graph, max_frames=max_frames, remap=remap):
        if result.coloured.camera is None:
            continue
        pending.append(result.coloured)
        while pending and (scored := score(pending[0])) is not False:
            frame = pending.pop(0)
            if scored:
                frames += 1
                returns += int(frame.cloud.size)
    if frames == 0:
        raise WeedsegError(f"no frame of {bag_dir} could be scored: the odometry does not cover the camera's "
                           f"exposures shifted by {shifts.min():+.3f} .. {shifts.max():+.3f} s")
    agreement = np.array([total.phi() for total in sums])
    if not np.any(np.isfinite(agreement)):
        raise WeedsegError(f"{bag_dir}: no raised return and vegetation pixel to line up (bare soil, or no plant seen)")
    configured = float(stage.wait.camera_time_offset)
    return OffsetScan(configured + shifts, agreement, configured, configured + _refined(shifts, agreement),
                      frames, returns)


def doubts(scan: OffsetScan) -> list[str]:
    """Why ``scan.best`` cannot be trusted, if it cannot: the agreement hardly changes with the offset (the
    robot stood still or saw few plants), or it is best at the edge of the offsets tried."""
    reasons = []
    finite = scan.agreement[np.isfinite(scan.agreement)]
    if finite.max() - finite.min() < MIN_CONTRAST:
        reasons.append(f"the agreement changes by less than {MIN_CONTRAST} over the offsets tried: the robot hardly "
                       "moved, or saw few plants; no offset can be told from this recording")
    best = int(np.nanargmax(scan.agreement))
    if best in (0, scan.offsets.size - 1):
        reasons.append("the best offset is at the edge of the range tried: run again with a larger --span")
    return reasons


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 recording directory (a moving robot over plants)")
    add_params_argument(parser)
    parser.add_argument("--span", type=float, default=0.15, metavar="S",
                        help="try offsets up to S seconds either side of the configured one (default 0.15)")
    parser.add_argument("--step", type=float, default=0.01, metavar="S", help="between trial offsets [s] (default 0.01)")
    parser.add_argument("--max-frames", type=int, default=60, metavar="N",
                        help="frames to score (default 60: 6 s of a 10 Hz camera)")
    parser.add_argument("--raised", type=float, default=RAISED_HEIGHT, metavar="M",
                        help=f"returns this high over the ground count as plants [m] (default {RAISED_HEIGHT})")


def run(args: argparse.Namespace) -> int:
    from weedseg_ros.tools.cli import parse_remaps

    scan = scan_offsets(args.bag, offset_grid(args.span, args.step), param_files=args.params,
                        namespace=args.namespace, remap=parse_remaps(args.remap), max_frames=args.max_frames,
                        raised_height=args.raised)
    print(f"{scan.frames} frames, {scan.returns} returns scored; agreement of raised returns and vegetation pixels:")
    best = int(np.nanargmax(scan.agreement))
    for k, (offset, value) in enumerate(zip(scan.offsets, scan.agreement)):
        marks = (["<- best"] if k == best else []) + (["(configured)"] if np.isclose(offset, scan.configured) else [])
        print(f"  camera_time_offset {offset:+.3f} s: {value:.4f}", *marks)
    reasons = doubts(scan)
    for reason in reasons:
        print(f"weedseg_ros camera-offset: {reason}", file=sys.stderr)
    print(f"best: camera_time_offset: {scan.best:.3f}  (the colouriser's parameter in your robot's file; "
          f"configured {scan.configured:.3f})")
    return 1 if reasons else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros camera-offset``)."""
    return console_main("weedseg_ros camera-offset", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
