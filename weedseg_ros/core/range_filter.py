"""Edge-preserving range smoothing along the scan lines of one lidar scan (numpy only).

A spinning lidar's range noise (VLP-16: about 2-3 cm, one sigma) moves each point along its own beam.  The
beams of one laser (a ``ring``) sweep the field at fine azimuth steps, so on the ground at a grazing angle the
noise is mostly a *horizontal* shift: a point on a weed leaf lands 2-3 cm beside it, where the camera sees
soil.  Neighbours along the scan line see nearly the same range on one surface, so each range is moved by
two mean-shift steps over its ``half_window`` neighbours on each side (and itself): first to the mean of
the ranges within ``tolerance`` of its own range (the surface it lies on, also on the narrow side of an
edge: a stem, a leaf tip), then to the mean of those within ``tolerance`` of that mean (the surface
averaged without the pull of the point's own noise).  A range thus moves by at most 2 x ``tolerance``, and
edges stay sharp: at a plant's silhouette the range jumps by far more than the noise, and the two surfaces
are not mixed.  Each point moves along its beam only: ``x, y, z`` (and a ``range`` field, if any) are
scaled by ``smoothed / measured``; direction, ``ring`` and every other field are unchanged.

Scan lines by layout (:func:`scan_lines`):

* organized clouds (2-D, both sides > 1): the axis along which ``ring`` changes least; without ``ring``
  (or on a tie) the longer axis, as a scan line has more samples than there are lasers;
* flat clouds (1-D, or height 1 as a PointCloud2 says "unordered") with a ``ring`` field, e.g. drivers that
  drop "no return" points: each ring ordered by azimuth;
* a line scan (``line_scan=True``): the flat cloud in its beam order.

A flat 3-D cloud without ``ring`` (or with more than ``MAX_RINGS`` distinct values: not laser numbers), or a
square organized cloud without ``ring``, has no known scan order: it is returned unchanged (layout
``"unordered"``).  Points with no return (non-finite, or at the origin as some drivers mark it) neither move
nor are averaged in.  Ranges must come in the lidar's own frame (beams from its origin).
"""

from __future__ import annotations

import numpy as np

from weedseg_ros.core import cloud as cloudlib
from weedseg_ros.errors import ConfigError

__all__ = ["LAYOUTS", "MAX_RINGS", "scan_lines", "smooth_ranges"]

LAYOUTS = ("organized", "rings", "line", "unordered", "off")
MAX_RINGS = 1024  # more distinct 'ring' values than any lidar has lasers: the field holds something else
_FAR = np.float32(1e30)  # sentinel range of "no return" and of the padding (9 of them still fit in float32)


def _organized_along_axis0(cloud: np.ndarray) -> bool | None:
    """Whether an organized cloud's scan lines run along axis 0 (None: cannot tell)."""
    if "ring" in (cloud.dtype.names or ()):
        ring = cloud["ring"]
        changes0 = np.count_nonzero(ring[1:, :] != ring[:-1, :]) / ring[1:, :].size
        changes1 = np.count_nonzero(ring[:, 1:] != ring[:, :-1]) / ring[:, 1:].size
        if changes0 != changes1:  # one odd record (a zeroed no-return) does not flip it
            return changes0 < changes1
    if cloud.shape[0] == cloud.shape[1]:
        return None
    return cloud.shape[0] > cloud.shape[1]


def scan_lines(cloud: np.ndarray, *, line_scan: bool = False, separation: int = 1) -> tuple[np.ndarray | None, str]:
    """(index matrix of the scan lines into ``cloud.reshape(-1)``, -1 for no point; layout).

    Organized: one row per scan line.  Flat with rings: one row, the rings one after the other with
    ``separation`` -1 entries between them (memory O(points) whatever the number of rings).  ``None`` for
    the ``"unordered"`` layout.  See the module docstring for the rules.
    """
    if cloud.ndim == 2 and min(cloud.shape) > 1:
        along_axis0 = _organized_along_axis0(cloud)
        if along_axis0 is None:
            return None, "unordered"
        index = np.arange(cloud.size, dtype=np.intp).reshape(cloud.shape)
        return (index.T if along_axis0 else index), "organized"
    flat = cloud.reshape(-1)
    if line_scan:
        return np.arange(flat.size, dtype=np.intp)[None, :], "line"
    if "ring" not in (flat.dtype.names or ()):
        return None, "unordered"
    ring = flat["ring"]
    azimuth = np.arctan2(flat["y"].astype(np.float64), flat["x"].astype(np.float64))
    order = np.lexsort((azimuth, ring))
    ring_index = np.cumsum(np.r_[False, ring[order][1:] != ring[order][:-1]])
    if ring_index.size and ring_index[-1] >= MAX_RINGS:
        return None, "unordered"
    position = np.arange(order.size) + ring_index * separation
    line = np.full(int(position[-1]) + 1 if position.size else 0, -1, dtype=np.intp)
    line[position] = order
    return line[None, :], "rings"


def smooth_ranges(cloud: np.ndarray, half_window: int, tolerance: float, *,
                  line_scan: bool = False) -> tuple[np.ndarray, str]:
    """(``cloud`` with each point moved along its beam to its scan line's local mean range; layout).

    ``half_window`` 0 returns ``cloud`` itself (layout ``"off"``); so does an unordered flat 3-D cloud
    (``"unordered"``).  Otherwise a new array of the same shape and dtype is returned.
    """
    if isinstance(half_window, bool) or not isinstance(half_window, (int, np.integer)) or half_window < 0:
        raise ConfigError(f"half_window={half_window!r} must be a non-negative integer")
    if not tolerance >= 0.0:
        raise ConfigError(f"tolerance={tolerance!r} must be >= 0")
    cloudlib.require_xyz(cloud)
    if half_window == 0 or cloud.size == 0:
        return cloud, "off"
    lines, layout = scan_lines(cloud, line_scan=line_scan, separation=half_window)
    if lines is None:
        return cloud, layout
    flat = cloud.reshape(-1)
    with np.errstate(invalid="ignore", over="ignore"):
        x, y, z = (flat[name].astype(np.float32) for name in "xyz")
        measured = np.sqrt(x * x + y * y + z * z)
        valid = np.isfinite(measured) & (measured > 0.0)
    # Ranges on the scan lines, padded by the window on both ends (no wrap-around: the two ends of a sweep are
    # a sweep period apart).  No return and padding hold a far sentinel instead of NaN: never within the
    # tolerance of a real range, and no NaN arithmetic in the loop.
    on_line = lines >= 0
    taken = lines[on_line]
    samples = lines.shape[1]
    padded = np.full((lines.shape[0], samples + 2 * half_window), _FAR, dtype=np.float32)
    line_range = padded[:, half_window:half_window + samples]
    line_range[on_line] = np.where(valid[taken], measured[taken], _FAR)
    # Two mean-shift steps: the mean of the window's ranges within ``tolerance`` of the point's own range,
    # then of those within ``tolerance`` of that mean.  The first finds the surface the point lies on (the
    # narrow side of an edge too: a stem, a leaf tip), the second averages that surface without the bias the
    # noisy own range gives the first.  (A point always counts itself in the first step; in the second the
    # mean it looks around is within the tolerance of at least the value that pulled it there.)
    tolerance = np.float32(tolerance)
    difference = np.empty_like(line_range)
    close = np.empty(line_range.shape, dtype=bool)
    smoothed = line_range
    for _ in range(2):
        total = np.zeros_like(line_range)
        members = np.zeros(line_range.shape, dtype=np.float32)
        for k in range(2 * half_window + 1):
            window = padded[:, k:k + samples]
            np.subtract(window, smoothed, out=difference)
            np.abs(difference, out=difference)
            np.less_equal(difference, tolerance, out=close)
            np.multiply(window, close, out=difference)
            total += difference
            members += close
        with np.errstate(invalid="ignore", divide="ignore"):
            smoothed = total / members
    scale = np.ones(flat.size, dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale[taken] = smoothed[on_line] / line_range[on_line]
    scale[~(valid & np.isfinite(scale))] = 1.0
    out = flat.copy()
    scaled_fields = ["x", "y", "z"]
    if "range" in out.dtype.names and out.dtype["range"].kind in "fiu":  # Ouster, LaserScan-derived clouds
        scaled_fields.append("range")
    for name in scaled_fields:
        out[name] = _scaled(flat[name], scale)
    return out.reshape(cloud.shape), layout


def _scaled(values: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``values * scale`` in ``values``' own type (integers rounded and kept in range)."""
    result = values.astype(np.float64) * scale
    if values.dtype.kind in "iu":
        info = np.iinfo(values.dtype)
        result = np.clip(np.rint(result), info.min, info.max)
    return result.astype(values.dtype)
