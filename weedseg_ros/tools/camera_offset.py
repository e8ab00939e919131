"""``weedseg_ros camera-offset BAG``: the camera's time offset (``camera_time_offset``) and turn from a recording.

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

With ``--rotation`` a second pass, at the best offset, turns the camera about each of its optical axes by up
to ``--angle-span`` degrees (tilt about x: the image up or down; pan about y: left or right; roll about the
optical axis) and prints the turns that line them up best and the ``camera_to_base`` turned by them.  The
tilt is measured after the time offset has taken what it can explain, so a tilt error that a time offset
mimics (below) shows as an offset, not as a tilt.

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
from weedseg_ros.core.colourise import Colouriser, sample_nearest
from weedseg_ros.core.illumination import vegetation_mask
from weedseg_ros.core.transforms import invert_transform, make_transform, rotation_from_rpy, rpy_from_rotation
from weedseg_ros.errors import ConfigError, PoseUnavailableError, WeedsegError
from weedseg_ros.tools.cli import add_params_argument, console_main

__all__ = ["OffsetScan", "RotationScan", "scan_offsets", "scan_rotations", "offset_grid", "angle_grid", "doubts",
           "add_arguments", "run", "main"]

#: the camera's optical axes the rotation pass turns it about, with what a turn does to the image
OPTICAL_AXES = (("x", "tilt: up / down"), ("y", "pan: left / right"), ("z", "roll: about the optical axis"))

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


@dataclasses.dataclass(frozen=True)
class RotationScan:
    """The agreement per turn of the camera about each optical axis (``OPTICAL_AXES``) at the offset used.

    ``angles`` [deg] are the trial turns, ``agreement`` (3, len(angles)) their phi correlation per axis in the
    last sweep (on top of the turns found before it), ``best`` the total turn found per axis [deg],
    ``camera_to_base`` the calibration turned by them ``[x, y, z, roll, pitch, yaw]``; ``before`` and ``after``
    the agreement with the calibration given and with the turned one.
    """

    angles: np.ndarray
    agreement: np.ndarray
    best: tuple[float, float, float]
    camera_to_base: tuple[float, ...]
    frames: int
    before: float  # the agreement with the calibration given
    after: float  # with the camera turned by ``best``


def _grid(span: float, step: float, limit: float, unit: str) -> np.ndarray:
    if not (np.isfinite(span) and np.isfinite(step)) or step <= 0 or span < 0 or span > limit:
        raise ConfigError(f"span {span} and step {step}: need 0 <= span <= {limit} {unit} and step > 0")
    n = int(np.floor(span / step + 1e-9))
    if n > 200:
        raise ConfigError(f"{2 * n + 1} trial values: use a larger step (at most 401)")
    return np.arange(-n, n + 1) * step


def offset_grid(span: float, step: float) -> np.ndarray:
    """Trial shifts from ``-span`` to ``+span`` [s] in ``step``s, 0 included (ConfigError for a bad grid)."""
    return _grid(span, step, 0.5, "s")


def angle_grid(span: float, step: float) -> np.ndarray:
    """Trial turns from ``-span`` to ``+span`` [deg] in ``step``s, 0 included (ConfigError for a bad grid)."""
    return _grid(span, step, 10.0, "deg")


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


def _optical_turn(axis: int, angle_deg: float) -> np.ndarray:
    """4x4 rotation of camera coordinates about optical axis ``axis`` (0 x, 1 y, 2 z) by ``angle_deg``."""
    angles = [0.0, 0.0, 0.0]
    angles[axis] = np.radians(angle_deg)
    return make_transform(rotation_from_rpy(*angles), np.zeros(3))


@dataclasses.dataclass
class _Frame:
    """What scoring a coloured frame needs: its returns, which of them stand raised, its image, vegetation mask,
    camera, pose and (time scan) the odometry's motion from its exposure to each shifted one."""

    cloud: np.ndarray
    raised: np.ndarray
    rgb_image: np.ndarray
    vegetation: np.ndarray
    camera: Any
    T_cam_odom: np.ndarray
    motions: list[np.ndarray]


def _frames(bag_dir: str | Path, shifts: np.ndarray, *, param_files: Sequence[str | Path] | None, namespace: str,
            remap: Mapping[str, str] | None, max_frames: int | None, raised_height: float,
            overrides: Mapping[str, Mapping[str, Any]] | None = None) -> tuple[Any, list[_Frame]]:
    """Colour ``bag_dir`` with its parameters (+ ``overrides``): the colourisation stage and every frame whose
    exposures shifted by ``shifts`` [s] the odometry covers (:class:`WeedsegError` when none does)."""
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, param_files_for, run_recording

    graph = OfflineGraph(GraphParameters.from_files(param_files_for(bag_dir, param_files), overrides,
                                                    namespace=namespace), extract_features=False)
    stage = graph.colourisation
    latest = int(round(float(np.max(shifts)) * 1e9))
    pending: list[Any] = []
    frames: list[_Frame] = []

    def taken(coloured: Any) -> bool:
        """Whether ``coloured`` is done with: kept (its shifted exposures covered) or left out (never covered)."""
        exposure = stage.exposure_ns(coloured.image_stamp_ns)
        newest = stage.history.newest_ns
        if newest is None or newest < exposure + latest:
            return False
        try:
            T_base_odom = invert_transform(stage.history.at(exposure))
            motions = [stage.history.at(exposure + int(round(s * 1e9))) @ T_base_odom for s in shifts]
        except PoseUnavailableError:
            return True
        points = xyz(coloured.cloud.reshape(-1))
        cloud = np.zeros(points.shape[0], [("x", np.float32), ("y", np.float32), ("z", np.float32)])
        cloud["x"], cloud["y"], cloud["z"] = points[:, 0], points[:, 1], points[:, 2]
        frames.append(_Frame(cloud, points[:, 2] > raised_height, coloured.rgb_image,
                             vegetation_mask(coloured.rgb_image), coloured.camera, coloured.T_cam_odom, motions))
        return True

    for result in run_recording(bag_dir, graph=graph, max_frames=max_frames, remap=remap):
        if result.coloured.camera is not None:
            pending.append(result.coloured)
        while pending and taken(pending[0]):
            pending.pop(0)
    if not frames:
        raise WeedsegError(f"no frame of {bag_dir} could be scored: the odometry does not cover the camera's "
                           f"exposures shifted by {np.min(shifts):+.3f} .. {np.max(shifts):+.3f} s")
    return stage, frames


def _agreement(frames: Sequence[_Frame], colouriser: Colouriser, poses: Any) -> np.ndarray:
    """The phi correlation of raised returns and vegetation pixels over ``frames`` per candidate camera pose
    (``poses(frame)``: the frame's ``T_cam_odom`` candidates); :class:`WeedsegError` when nothing lines up."""
    sums: list[_Agreement] = []
    for frame in frames:
        candidates = poses(frame)
        sums = sums or [_Agreement() for _ in candidates]
        for total, T_cam_odom in zip(sums, candidates):
            coloured = colouriser.colourise(frame.cloud, frame.rgb_image, frame.camera, T_cam_odom)
            seen = coloured["visible"] != 0
            total.add(frame.raised[seen], sample_nearest(frame.vegetation, coloured["u"][seen], coloured["v"][seen]))
    agreement = np.array([total.phi() for total in sums])
    if not np.any(np.isfinite(agreement)):
        raise WeedsegError("no raised return and vegetation pixel to line up (bare soil, or no plant seen)")
    return agreement


def _colouriser(stage: Any) -> Colouriser:
    """The stage's projection, keeping every point (flagged ``visible``)."""
    return Colouriser(dataclasses.replace(stage.colouriser.config, drop_invalid=False))


def scan_offsets(bag_dir: str | Path, shifts: np.ndarray, *, param_files: Sequence[str | Path] | None = None,
                 namespace: str = "/", remap: Mapping[str, str] | None = None, max_frames: int | None = None,
                 raised_height: float = RAISED_HEIGHT) -> OffsetScan:
    """Colour ``bag_dir`` with its parameters and score every frame at each of ``shifts`` [s] from the
    configured ``camera_time_offset`` (module docstring).  A frame whose shifted exposures the odometry does
    not cover (the recording's first and last moments) is left out.  :class:`WeedsegError` when no frame
    could be scored or nothing lines up."""
    shifts = np.asarray(shifts, np.float64)
    stage, frames = _frames(bag_dir, shifts, param_files=param_files, namespace=namespace, remap=remap,
                            max_frames=max_frames, raised_height=raised_height)

    def shifted(frame: _Frame) -> list[np.ndarray]:
        T_odom_cam = invert_transform(frame.T_cam_odom)
        return [invert_transform(motion @ T_odom_cam) for motion in frame.motions]

    agreement = _agreement(frames, _colouriser(stage), shifted)
    configured = float(stage.wait.camera_time_offset)
    return OffsetScan(configured + shifts, agreement, configured, configured + _refined(shifts, agreement),
                      len(frames), sum(frame.cloud.size for frame in frames))


def scan_rotations(bag_dir: str | Path, angles_deg: np.ndarray, *, camera_time_offset: float | None = None,
                   sweeps: int = 3, param_files: Sequence[str | Path] | None = None, namespace: str = "/",
                   remap: Mapping[str, str] | None = None, max_frames: int | None = None,
                   raised_height: float = RAISED_HEIGHT) -> RotationScan:
    """Turn the camera about its optical axes, one axis after the other (roll, pan, tilt; ``sweeps`` times,
    each axis turned on top of the turns found so far), at ``camera_time_offset`` (default the configured
    one): the best turns and the ``camera_to_base`` turned by them.  :class:`WeedsegError` as
    :func:`scan_offsets`."""
    angles = np.asarray(angles_deg, np.float64)
    overrides = None if camera_time_offset is None else {"colouriser": {"camera_time_offset": float(camera_time_offset)}}
    stage, frames = _frames(bag_dir, np.zeros(1), param_files=param_files, namespace=namespace, remap=remap,
                            max_frames=max_frames, raised_height=raised_height, overrides=overrides)
    colouriser = _colouriser(stage)

    def turned_by(turns: Sequence[np.ndarray]) -> np.ndarray:
        return _agreement(frames, colouriser, lambda frame: [turn @ frame.T_cam_odom for turn in turns])

    best = [0.0, 0.0, 0.0]
    rows = np.full((3, angles.size), np.nan)
    total = np.eye(4)
    for _ in range(max(int(sweeps), 1)):
        for axis in (2, 1, 0):
            rows[axis] = turned_by([_optical_turn(axis, angle) @ total for angle in angles])
            found = _refined(angles, rows[axis])
            best[axis] += found
            total = _optical_turn(axis, found) @ total
    before, after = turned_by([np.eye(4), total])
    T_base_cam = stage.T_base_cam @ invert_transform(total)
    calibration = (*(float(v) for v in T_base_cam[:3, 3]), *(float(v) for v in rpy_from_rotation(T_base_cam[:3, :3])))
    return RotationScan(angles, rows, (best[0], best[1], best[2]), calibration, len(frames), float(before), float(after))


def _doubts(agreement: np.ndarray, wider: str) -> list[str]:
    reasons = []
    finite = agreement[np.isfinite(agreement)]
    if finite.max() - finite.min() < MIN_CONTRAST:
        reasons.append(f"the agreement changes by less than {MIN_CONTRAST} over the values tried: the robot hardly "
                       "moved, or saw few plants; nothing can be told from this recording")
    if int(np.nanargmax(agreement)) in (0, agreement.size - 1):
        reasons.append(f"the best value is at the edge of the range tried: run again with a larger {wider}")
    return reasons


def doubts(scan: OffsetScan | RotationScan) -> list[str]:
    """Why a scan's best values cannot be trusted, if they cannot: the agreement hardly changes over the values
    tried (the robot stood still or saw few plants), or it is best at the edge of the range tried."""
    if isinstance(scan, OffsetScan):
        return _doubts(scan.agreement, "--span")
    return [f"turn about optical {axis}: {reason}" for (axis, _), row in zip(OPTICAL_AXES, scan.agreement)
            for reason in _doubts(row, "--angle-span")]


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
    parser.add_argument("--rotation", action="store_true",
                        help="then, at the best offset, turn the camera about its optical axes and print the "
                             "camera_to_base that lines up best")
    parser.add_argument("--angle-span", type=float, default=2.0, metavar="DEG",
                        help="turns tried up to DEG either way (default 2.0)")
    parser.add_argument("--angle-step", type=float, default=0.25, metavar="DEG", help="between turns (default 0.25)")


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
    print(f"best: camera_time_offset: {scan.best:.3f}  (the colouriser's parameter in your robot's file; "
          f"configured {scan.configured:.3f})")
    if args.rotation:
        turns = scan_rotations(args.bag, angle_grid(args.angle_span, args.angle_step), camera_time_offset=scan.best,
                               param_files=args.params, namespace=args.namespace, remap=parse_remaps(args.remap),
                               max_frames=args.max_frames, raised_height=args.raised)
        print(f"camera turned about its optical axes at camera_time_offset {scan.best:.3f} ({turns.frames} frames):")
        for (axis, meaning), best in zip(OPTICAL_AXES, turns.best):
            print(f"  {axis} ({meaning}): {best:+.2f} deg")
        print(f"  agreement {turns.before:.4f} with the calibration given, {turns.after:.4f} turned")
        reasons += doubts(turns)
        print("best: camera_to_base: [" + ", ".join(f"{v:.4f}" for v in turns.camera_to_base) + "]")
    for reason in reasons:
        print(f"weedseg_ros camera-offset: {reason}", file=sys.stderr)
    return 1 if reasons else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros camera-offset``)."""
    return console_main("weedseg_ros camera-offset", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
