"""Edge-preserving range smoothing along the scan lines of one lidar scan (numpy only).

A spinning lidar's range noise (VLP-16: about 2-3 cm, one sigma) moves each point along its own beam.  The
beams of one laser (a ``ring``) sweep the field at fine azimuth steps, so on the ground at a grazing angle the
noise is mostly a *horizontal* shift: a point on a weed leaf lands 2-3 cm beside it, where the camera sees
soil.  Neighbours along the scan line see nearly the same range on one surface, so each range is replaced by
the mean of the ranges, among its ``half_window`` neighbours on each side (and itself), that lie within
``tolerance`` of the window's median (or of the point's own range, if that is not: the narrow side of an
edge, a stem).  The median makes the choice of surface robust; the tolerance keeps edges: at the silhouette
of a plant the range jumps by far more than the noise and the two surfaces are not mixed.  Each point then moves along its beam only (direction, ``ring`` and every other field unchanged), by
``x, y, z *= smoothed / measured``.

Scan lines by layout (:func:`scan_lines`):

* organized (2-D) clouds: the axis along which ``ring`` is constant, or, without a ``ring`` field, the longer
  axis (a scan line always has more samples than there are lasers);
* flat clouds with a ``ring`` field (drivers that drop "no return" points): each ring ordered by azimuth;
* a line scan (``line_scan=True``): the flat cloud in its beam order.

A flat 3-D cloud without ``ring`` has no known scan order: it is returned unchanged (layout ``"unordered"``).
Points with no return (non-finite, or at the origin as some drivers mark it) neither move nor are averaged in.
Ranges must come in the lidar's own frame (beams from its origin).
"""

from __future__ import annotations

import numpy as np

from weedseg_ros.core import cloud as cloudlib
from weedseg_ros.errors import ConfigError

__all__ = ["LAYOUTS", "scan_lines", "smooth_ranges"]

LAYOUTS = ("organized", "rings", "line", "unordered", "off")
_FAR = np.float32(1e30)  # sentinel range of "no return" and of the padding (9 of them still fit in float32)


def scan_lines(cloud: np.ndarray, *, line_scan: bool = False) -> tuple[np.ndarray | None, str]:
    """(index matrix of the scan lines into ``cloud.reshape(-1)``, -1 where a line is shorter; layout).

    The matrix is ``None`` for the ``"unordered"`` layout.  See the module docstring for the rules.
    """
    names = cloud.dtype.names or ()
    if cloud.ndim == 2:
        index = np.arange(cloud.size, dtype=np.intp).reshape(cloud.shape)
        along_axis0 = cloud.shape[0] >= cloud.shape[1]
        if "ring" in names and min(cloud.shape) > 1:
            ring = cloud["ring"]
            along_axis0 = bool(np.all(ring == ring[:1, :]))
        return (index.T if along_axis0 else index), "organized"
    flat = cloud.reshape(-1)
    if line_scan:
        return np.arange(flat.size, dtype=np.intp)[None, :], "line"
    if "ring" not in names:
        return None, "unordered"
    ring = flat["ring"]
    azimuth = np.arctan2(flat["y"].astype(np.float64), flat["x"].astype(np.float64))
    order = np.lexsort((azimuth, ring))
    rings, starts, counts = np.unique(ring[order], return_index=True, return_counts=True)
    line = np.repeat(np.arange(rings.size), counts)
    position = np.arange(order.size) - np.repeat(starts, counts)
    matrix = np.full((rings.size, int(counts.max(initial=0))), -1, dtype=np.intp)
    matrix[line, position] = order
    return matrix, "rings"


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
    lines, layout = scan_lines(cloud, line_scan=line_scan)
    if lines is None:
        return cloud, layout
    flat = cloud.reshape(-1)
    x, y, z = (flat[name].astype(np.float32) for name in "xyz")
    with np.errstate(invalid="ignore", over="ignore"):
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
    for name, values in zip("xyz", (x, y, z)):
        out[name] = values * scale
    return out.reshape(cloud.shape), layout
