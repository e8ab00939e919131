"""Straight crop rows from a plant map's crop plants, and the crop-row prior's verdict (numpy only).

The rules are those of the plant map's **Crop-row prior** (:mod:`weedseg_ros.core.plant_map`): the driving
direction is the chord of the map's centre over the last stretch of travel (:func:`advance_path`,
:func:`driving_direction`), the rows' direction the one near it across which the crop plants are most
concentrated (:func:`row_direction`), the rows the bands of crop plants along it (:func:`row_lines`), and a
crop plant off every row a weed (:func:`apply_row_prior`).  Plants are ``plant_map.PLANT_DTYPE`` rows (the
fields ``x``, ``y``, ``radius``, ``label``, ``n_points`` are read).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from weedseg_ros.core.labels import CROP, WEED

__all__ = ["CropRows", "advance_path", "driving_direction", "row_direction", "row_lines", "apply_row_prior"]

_MAX_PATH = 4096  # centres kept for the driving direction (oldest dropped)


@dataclasses.dataclass(frozen=True)
class CropRows:
    """Straight crop rows in odom: unit ``direction`` (x, y) along them and the ``offsets`` of their lines
    across it (the coordinate along ``normal`` = ``direction`` turned +90 degrees), sorted."""

    direction: np.ndarray
    offsets: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        return np.array([-self.direction[1], self.direction[0]])

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance of every (x, y) row of ``xy`` to the nearest row line (+inf without rows)."""
        if self.offsets.size == 0:
            return np.full(xy.shape[0], np.inf)
        u = np.asarray(xy, np.float64).reshape(-1, 2) @ self.normal
        return np.abs(u[:, None] - self.offsets[None, :]).min(axis=1)


def advance_path(path: np.ndarray, centre: np.ndarray, step: float, distance: float) -> np.ndarray:
    """``path`` with ``centre`` appended when it moved at least ``step`` from the newest one, trimmed to start at
    the newest entry at least ``distance`` from it (and to ``_MAX_PATH`` entries)."""
    centre = np.asarray(centre, np.float64).reshape(1, 2)
    if not np.isfinite(centre).all():
        return path
    if path.shape[0] and np.hypot(*(centre[0] - path[-1])) < step:
        return path
    path = np.concatenate([path, centre])[-_MAX_PATH:]
    far = np.flatnonzero(np.hypot(*(path - path[-1]).T) >= distance)
    return path[far[-1]:] if far.size else path


def driving_direction(path: np.ndarray, distance: float) -> np.ndarray | None:
    """Unit chord from the oldest to the newest centre of ``path`` when they are at least ``distance`` apart,
    else None."""
    if path.shape[0] < 2:
        return None
    chord = path[-1] - path[0]
    length = float(np.hypot(*chord))
    return chord / length if length >= distance and np.isfinite(length) else None


def row_direction(xy: np.ndarray, weight: np.ndarray, direction: np.ndarray, tolerance: float,
                  max_angle: float) -> np.ndarray:
    """The rows' direction from the crop plants' centres ``xy`` (N, 2, finite) weighted by ``weight`` (their
    returns): of the candidates within ``max_angle`` (radians) of the driving ``direction`` (steps of 0.5
    degree, then 0.05), the one across which their weighted histogram (bins of ``tolerance`` / 4) is most
    concentrated (largest sum of squared bin weights; ties: the least turn)."""
    direction = np.asarray(direction, np.float64)
    if xy.shape[0] == 0:
        return direction
    xy = xy - xy.mean(axis=0)
    bin_size = tolerance / 4
    best = float(np.arctan2(direction[1], direction[0]))
    for step, span in ((np.deg2rad(0.5), max_angle), (np.deg2rad(0.05), np.deg2rad(0.5))):
        turns = np.arange(-np.floor(span / step), np.floor(span / step) + 1) * step
        angles = best + turns[np.argsort(np.abs(turns), kind="stable")]
        u = xy @ np.vstack([-np.sin(angles), np.cos(angles)])  # (N, angles): across-row coordinates
        cells = np.floor(u / bin_size).astype(np.int64)
        cells -= cells.min(axis=0)
        width = int(cells.max()) + 1
        counts = np.bincount((cells + np.arange(angles.size) * width).ravel(),
                             weights=np.repeat(np.asarray(weight, np.float64)[:, None], angles.size, axis=1).ravel(),
                             minlength=angles.size * width)
        best = float(angles[int(np.argmax((counts.reshape(angles.size, width) ** 2).sum(axis=1)))])
    return np.array([np.cos(best), np.sin(best)])


def row_lines(plants: np.ndarray, direction: np.ndarray, tolerance: float, min_share: float,
              min_length: float) -> CropRows:
    """Straight rows along ``direction`` through the crop plants of ``plants``: the band of width 2
    ``tolerance`` across the rows whose crop plant centres hold the most returns (``n_points``) is a row at
    their weighted mean offset if it holds at least ``min_share`` of the first row's returns and its plants
    (centre +- radius) span at least ``min_length`` along the rows; its plants and those within another
    ``tolerance`` of it are set aside and the next band is searched."""
    rows = CropRows(np.asarray(direction, np.float64), np.zeros(0))
    crop = plants[(plants["label"] == CROP) & np.isfinite(plants["x"]) & np.isfinite(plants["y"])]
    xy = np.column_stack([crop["x"], crop["y"]]).astype(np.float64)
    u = xy @ rows.normal
    order = np.argsort(u, kind="stable")
    u, along = u[order], (xy @ rows.direction)[order]
    radius, weight = crop["radius"][order].astype(np.float64), crop["n_points"][order].astype(np.float64)
    offsets: list[float] = []
    first = 0.0
    while u.size:
        cum = np.concatenate([[0.0], np.cumsum(weight)])
        end = np.searchsorted(u, u + 2 * tolerance, side="right")  # band [u_i, u_i + 2 tol]
        support = cum[end] - cum[np.arange(u.size)]
        i = int(np.argmax(support))
        if support[i] <= 0 or support[i] < min_share * first:
            break
        band = slice(i, int(end[i]))
        offset = float(np.average(u[band], weights=np.maximum(weight[band], 1e-12)))
        if (along[band] + radius[band]).max() - (along[band] - radius[band]).min() >= min_length:
            first = first or float(support[i])
            offsets.append(offset)
        keep = np.abs(u - offset) > 2 * tolerance
        keep[band] = False
        u, along, radius, weight = u[keep], along[keep], radius[keep], weight[keep]
    return CropRows(rows.direction, np.sort(np.asarray(offsets, np.float64)))


def apply_row_prior(plants: np.ndarray, rows: CropRows | None, tolerance: float, outside: float) -> np.ndarray:
    """``plants`` with every crop plant whose disc (centre, radius) is farther than ``tolerance`` from every row
    of ``rows`` labelled WEED (its confidence kept) -- a centre beyond the outermost rows only up to ``outside``
    from them (farther, a row not seen yet may be there); unchanged when ``rows`` is None or has no row."""
    if rows is None or rows.offsets.size == 0 or plants.size == 0:
        return plants
    out = plants.copy()
    xy = np.column_stack([out["x"], out["y"]]).astype(np.float64)
    u = xy @ rows.normal
    inside = (u >= rows.offsets[0] - outside) & (u <= rows.offsets[-1] + outside)
    off_row = (out["label"] == CROP) & (rows.distance(xy) - out["radius"].astype(np.float64) > tolerance) & inside
    out["label"][off_row] = WEED
    return out
