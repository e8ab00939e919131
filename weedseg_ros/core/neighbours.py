"""Exact k nearest neighbours of 3-D points: OpenCV's FLANN single k-d tree, queried in spatial order.

FLANN's ``KDTreeSingleIndex`` searches exactly (no approximation for one tree with ``eps`` 0).  It works in
float32: the points are centred on their bounding box first, so only neighbours at (relatively) equal
distances within float32 rounding can be ranked differently from a float64 search.  The queries are sorted by
their cell on a coarse grid before the search: neighbouring queries then visit the same tree nodes, which
keeps the search in cache.  Among points at the same distance as the k-th neighbour, which one is taken is
unspecified (for duplicated points the coordinates, hence anything computed from them, are the same).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["NeighbourIndex", "knn"]

_FLANN_KDTREE_SINGLE = 4
_LEAF_SIZE = 8
# Query sort cells hold about this many points (on a surface-like cloud): a few leaves of the tree.
_SORT_CELL_POINTS = 64


class NeighbourIndex:
    """A k-d tree over ``points`` (N, 3), finite (the caller drops the others), for k-NN queries."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, np.float64)
        self.size = self.points.shape[0]
        if self.size:
            self._low, self._high = _column_min(self.points), _column_max(self.points)
            centred = self.points - 0.5 * (self._low + self._high)
            self._centred = np.ascontiguousarray(centred, np.float32)
            self._index = cv2.flann_Index(
                self._centred, {"algorithm": _FLANN_KDTREE_SINGLE, "leaf_max_size": _LEAF_SIZE}
            )

    def query(self, rows: np.ndarray, k: int, radius: float = 0.0) -> np.ndarray:
        """Indices (M, k) of the k nearest points to each of the points ``rows`` (M,), the point included.

        With ``radius`` > 0 only neighbours closer than ``radius`` count (distances in float64).  Slots without
        a neighbour (N < k, or the radius) hold the index N.  The neighbours of a row are in no particular order.
        """
        rows = np.asarray(rows, np.int64).reshape(-1)
        out = np.full((rows.size, k), self.size, np.int64)
        if self.size == 0 or rows.size == 0:
            return out
        order = _spatial_order(self.points[rows], self._low, self._high, self.size)
        take = min(k, self.size)
        wide = min(take + 1, self.size)  # one more, to see whether the k-th is a near tie
        found, squared = self._index.knnSearch(self._centred[rows[order]], wide, params={"checks": -1})
        out[order, :take] = found[:, :take]
        if wide > take:
            # float32 rounding can swap the k-th and the next neighbour where their distances nearly tie:
            # re-rank those rows' wider neighbourhoods in float64
            distance = np.sqrt(squared[:, take - 1 : take + 1].astype(np.float64))
            tie = distance[:, 1] - distance[:, 0] <= 2.0 * self._tolerance(distance[:, 0])
            if np.any(tie):
                out[order[tie]] = self._exact(rows[order[tie]], take, k)
        if radius > 0:
            _drop_beyond(out, self.points, rows, radius)
        return out


    def _tolerance(self, distance: np.ndarray) -> np.ndarray:
        """Bound of the error of a float32 distance: coordinate rounding plus the arithmetic."""
        scale = float(np.max(np.abs(self._centred)))
        return 4.0 * np.finfo(np.float32).eps * (scale + distance)

    def _exact(self, rows: np.ndarray, take: int, k: int) -> np.ndarray:
        """The k nearest of ``rows`` ranked in float64 among a float32 candidate set wide enough to hold them."""
        out = np.full((rows.size, k), self.size, np.int64)
        wide = min(2 * take + 8, self.size)
        while True:
            found, squared = self._index.knnSearch(self._centred[rows], wide, params={"checks": -1})
            found = found.astype(np.int64)
            offset = self.points[found] - self.points[rows][:, None, :]
            exact = np.sqrt(np.sum(offset * offset, axis=2))
            kth = np.sort(exact, axis=1)[:, take - 1]
            # every point within the k-th distance (plus the error) must be among the candidates
            covered = np.sqrt(squared[:, -1].astype(np.float64)) > kth + 2.0 * self._tolerance(kth)
            if np.all(covered) or wide == self.size:
                break
            wide = min(2 * wide, self.size)
        nearest = np.argsort(exact, axis=1, kind="stable")[:, :take]
        out[:, :take] = np.take_along_axis(found, nearest, axis=1)
        return out


def knn(points: np.ndarray, k: int, radius: float = 0.0, query: np.ndarray | None = None) -> np.ndarray:
    """:meth:`NeighbourIndex.query` of the ``query`` rows (default: every point) of a new index over ``points``."""
    index = NeighbourIndex(points)
    return index.query(np.arange(index.size) if query is None else query, k, radius)


def _spatial_order(points: np.ndarray, low: np.ndarray, high: np.ndarray, n: int) -> np.ndarray:
    """A permutation of ``points`` sorting them by their cell on a grid of ~``_SORT_CELL_POINTS`` per cell."""
    extent = np.sort(high - low)
    area = max(float(extent[1] * extent[2]), 1e-12)
    side = max(float(np.sqrt(area * _SORT_CELL_POINTS / n)), float(extent[2]) / 4096, 1e-9)
    cell = ((points - low) / side).astype(np.int64)
    dims = (high - low) / side + 2
    key = (cell[:, 2] * int(dims[1]) + cell[:, 1]) * int(dims[0]) + cell[:, 0]
    return np.argsort(key, kind="stable")


def _drop_beyond(found: np.ndarray, points: np.ndarray, query: np.ndarray, radius: float) -> None:
    """Replace neighbours at distance >= ``radius`` from their query by the sentinel N (in place)."""
    n = points.shape[0]
    valid = found < n
    neighbour = np.where(valid, found, 0)
    squared = np.zeros(found.shape)
    for axis in range(3):
        column = points[:, axis]
        squared += (column[neighbour] - column[query][:, None]) ** 2
    found[valid & (squared >= radius * radius)] = n


# numpy reduces over a short axis (the 3 coordinates) slowly: reduce each column instead
def _column_min(values: np.ndarray) -> np.ndarray:
    return np.array([values[:, axis].min() for axis in range(values.shape[1])])


def _column_max(values: np.ndarray) -> np.ndarray:
    return np.array([values[:, axis].max() for axis in range(values.shape[1])])
