"""sensor_msgs/LaserScan -> structured point cloud in the scanner frame.

Beam ``i`` points at ``angle_min + i * angle_increment`` in the sensor's x-y plane (z = 0) and was measured
``i * time_increment`` seconds after the scan's header stamp.  Returns outside ``[range_min, range_max]``
and non-finite ones (REP 117: -inf "too close", +inf "no return", NaN "invalid") are dropped, so every
point is a real measurement.  Each point carries ``intensity`` (0 when the scan has none), ``range``,
``time`` (float32 s from the scan start) and the beam ``angle``.

Malformed scans (zero / non-finite angle increment, non-finite limits, intensities whose length differs
from ranges, non-numeric arrays, ...) raise :class:`~weedseg_ros.errors.LaserScanFormatError`.  Works on
rclpy messages (``array.array('f')``) and duck-typed rosbags messages (numpy float32 arrays).
"""

from __future__ import annotations

import array
import numbers
from typing import Any

import numpy as np

from weedseg_ros.errors import LaserScanFormatError

__all__ = ["SCAN_DTYPE", "scan_to_cloud", "scan_angles"]

# A scan spans at most one turn; anything beyond two turns (or angles beyond +-4 pi) is a corrupt message.
_MAX_ABS_ANGLE = 4.0 * np.pi
_FLOAT32_MAX = float(np.finfo(np.float32).max)

SCAN_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("range", "<f4"), ("time", "<f4"), ("angle", "<f4")]
)


def _scalar(msg: Any, name: str) -> float:
    try:
        value = getattr(msg, name)
    except AttributeError as err:
        raise LaserScanFormatError(f"{type(msg).__name__} has no field {name!r}; not a LaserScan") from err
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise LaserScanFormatError(f"LaserScan {name}={value!r} is not a number")
    return float(value)


def _values(msg: Any, name: str) -> np.ndarray:
    try:
        value = getattr(msg, name)
    except AttributeError as err:
        raise LaserScanFormatError(f"{type(msg).__name__} has no field {name!r}; not a LaserScan") from err
    if isinstance(value, array.array) and value.typecode == "f":
        return np.frombuffer(value, dtype=np.float32)
    if isinstance(value, (str, bytes)):
        raise LaserScanFormatError(f"LaserScan {name} must be numbers, got {type(value).__name__}")
    try:
        values = np.asarray(value)
        if values.dtype.kind not in "fiu":
            raise TypeError(f"dtype {values.dtype}")
        with np.errstate(over="ignore"):  # |value| > float32 max becomes inf: "no valid return"
            return values.astype(np.float32, copy=False).reshape(-1)
    except (TypeError, ValueError) as err:
        raise LaserScanFormatError(f"LaserScan {name} must be a sequence of numbers: {err}") from err


def scan_angles(msg: Any) -> np.ndarray:
    """Beam angles (float64 radians) of every entry of ``msg.ranges``."""
    angle_min = _scalar(msg, "angle_min")
    increment = _scalar(msg, "angle_increment")
    if not np.isfinite(angle_min) or not np.isfinite(_scalar(msg, "angle_max")):
        raise LaserScanFormatError("LaserScan angle_min/angle_max are not finite")
    if not np.isfinite(increment) or increment == 0.0:
        raise LaserScanFormatError(f"LaserScan angle_increment={increment} must be finite and non-zero")
    beams = _values(msg, "ranges").size
    span = abs(increment) * max(beams - 1, 0)
    if abs(angle_min) > _MAX_ABS_ANGLE or abs(_scalar(msg, "angle_max")) > _MAX_ABS_ANGLE or span > _MAX_ABS_ANGLE:
        raise LaserScanFormatError(
            f"LaserScan angles (min {angle_min}, increment {increment} x {beams} beams) exceed two full turns"
        )
    return angle_min + increment * np.arange(beams, dtype=np.float64)


def scan_to_cloud(msg: Any) -> np.ndarray:
    """Structured (N,) cloud of the valid returns of a LaserScan (fields: see :data:`SCAN_DTYPE`)."""
    ranges = _values(msg, "ranges")
    intensities = _values(msg, "intensities")
    angles = scan_angles(msg)
    time_increment = _scalar(msg, "time_increment")
    range_min, range_max = _scalar(msg, "range_min"), _scalar(msg, "range_max")
    if not np.isfinite(time_increment) or time_increment < 0.0 or time_increment * ranges.size > _FLOAT32_MAX:
        raise LaserScanFormatError(f"LaserScan time_increment={time_increment} must be finite, >= 0 and fit float32 times")
    if not np.isfinite(range_min) or np.isnan(range_max) or range_min < 0.0 or range_max < range_min:
        raise LaserScanFormatError(f"LaserScan range limits [{range_min}, {range_max}] are invalid")
    if intensities.size not in (0, ranges.size):
        raise LaserScanFormatError(f"LaserScan has {intensities.size} intensities for {ranges.size} ranges")
    with np.errstate(invalid="ignore", over="ignore"):
        keep = np.isfinite(ranges) & (ranges >= np.float32(range_min)) & (ranges <= np.float32(range_max))
    index = np.flatnonzero(keep)
    kept_ranges = ranges[index].astype(np.float64)
    kept_angles = angles[index]
    cloud = np.zeros(index.size, dtype=SCAN_DTYPE)
    cloud["x"] = kept_ranges * np.cos(kept_angles)
    cloud["y"] = kept_ranges * np.sin(kept_angles)
    cloud["range"] = kept_ranges
    cloud["angle"] = kept_angles
    cloud["time"] = index * time_increment
    if intensities.size:
        cloud["intensity"] = intensities[index]
    return cloud
