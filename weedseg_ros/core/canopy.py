"""Plant-scale features from the top view of a levelled cloud: how tall and how wide the canopy around a point is.

A point's own height says little about its plant: the tip of a large crop leaf lies as low as a small weed,
and one lidar return's height is as uncertain as a seedling is tall.  These features average over squares in
the ground plane, on a grid of ``cell``-sized cells fixed in the cloud's frame (cell
``(floor(x / cell), floor(y / cell))``; the square of a radius holds the cells at most ``floor(radius /
cell)`` cells away along x and along y from the query point's cell).  Per query point, over all points in
the cells of its squares:

* ``mean``   -- the mean ``z`` within ``radius``: the canopy height of the point's plant and its surroundings;
* ``relief`` -- ``mean`` minus the mean ``z`` within ``ground_radius`` (a wider square: the plant and the soil
  around it), how much the canopy stands out of its surroundings (ridges and furrows the levelled plane
  does not follow cancel out);
* ``std``    -- the standard deviation of ``z`` within ``radius`` (population);
* ``cover``  -- the fraction of the points within ``radius`` that lie more than ``min_height`` above the mean
  ``z`` within ``ground_radius`` of their own cell: the raised share of the point's surroundings,
  independent of the point density.

Sums over the squares come from box filters and integral images.  The query points are grouped by square
tiles of ``_TILE`` cells; each group's grid spans its query cells and the cells within ``radius +
ground_radius`` around them (all that their features read), so memory is bounded for any cloud extent and a
point's features do not depend on which other points are queried (but for the float64 rounding of the sums,
below float32 resolution).  Points must be finite (the caller drops the others).

:func:`blob_features` measures the same scale in the camera image, where a plant is hundreds of pixels and
no range noise blurs it: the image's vegetation (``ExG`` above its Otsu threshold,
:func:`weedseg_ros.core.illumination.vegetation_mask`) is split into 8-connected blobs, and per sampled pixel

* ``area``  -- ``log(1 + pixels)`` of the blob the pixel lies in (0 on soil): the size of the plant (or of
  the plants that touch it) in the image;
* ``depth`` -- the pixel's Euclidean distance to the nearest soil pixel [px] (0 on soil; up to the image
  size if there is no soil): how wide the leaf or rosette is at that point;
* ``cover`` -- the vegetation fraction of the ``window`` x ``window`` square around the pixel;
* ``r``, ``g`` -- the mean chromaticities ``R/(R+G+B)``, ``G/(R+G+B)`` of the vegetation pixels in that
  square (1/3 where it holds none, as for a black pixel): the colour of the plant around the point, also for
  a return whose own pixel missed a thin leaf.

Windows reflect at the image borders (cv2.BORDER_REFLECT_101).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from weedseg_ros.core.illumination import colour_planes, vegetation_mask_of
from weedseg_ros.errors import ConfigError

__all__ = ["BLOB_NAMES", "CANOPY_NAMES", "blob_features", "canopy_features"]

CANOPY_NAMES = ("mean", "relief", "std", "cover")
BLOB_NAMES = ("area", "depth", "cover", "r", "g")
_TILE = 256


def _box_sums(integral: np.ndarray, rows: np.ndarray, cols: np.ndarray, reach: int) -> np.ndarray:
    """Sums over the squares of ``reach`` cells around the cells (rows, cols) of a grid from its integral
    image (shape grid + 1); the square is cut at the grid's edges."""
    height, width = integral.shape[0] - 1, integral.shape[1] - 1
    top, bottom = np.clip(rows - reach, 0, height), np.clip(rows + reach + 1, 0, height)
    left, right = np.clip(cols - reach, 0, width), np.clip(cols + reach + 1, 0, width)
    return integral[bottom, right] - integral[top, right] - integral[bottom, left] + integral[top, left]


def canopy_features(points: np.ndarray, rows: np.ndarray, *, cell: float, radius: float, ground_radius: float,
                    min_height: float) -> np.ndarray:
    """(M, 4) float32 ``mean``, ``relief``, ``std``, ``cover`` (:data:`CANOPY_NAMES`) of the ``rows`` (an index
    array into ``points``) of the finite (N, 3) ``points``; the squares hold all of them."""
    if cell <= 0 or radius < 0 or ground_radius < 0:
        raise ConfigError(f"canopy cell {cell}, radius {radius}, ground_radius {ground_radius} must be > 0, >= 0, >= 0")
    points = np.asarray(points, np.float64)
    rows = np.asarray(rows, np.int64)
    out = np.full((rows.size, len(CANOPY_NAMES)), np.nan, np.float32)
    if rows.size == 0:
        return out
    ix = np.floor(points[:, 0] / cell).astype(np.int64)
    iy = np.floor(points[:, 1] / cell).astype(np.int64)
    z = points[:, 2]
    reach, ground_reach = int(math.floor(radius / cell + 1e-9)), int(math.floor(ground_radius / cell + 1e-9))
    # the cover of a tile's cells reads the ground of the cells within reach, each from the cells within
    # ground_reach of it: the tile's grid reaches that far around the tile
    margin = reach + ground_reach
    tile_x, tile_y = ix[rows] // _TILE, iy[rows] // _TILE
    span = int(tile_y.max() - tile_y.min()) + 1
    keys, tile_of_row = np.unique((tile_x - tile_x.min()) * span + (tile_y - tile_y.min()), return_inverse=True)
    tile_of_row = tile_of_row.reshape(-1)
    ground_box = (2 * ground_reach + 1, 2 * ground_reach + 1)
    for k in range(keys.size):
        mine = np.flatnonzero(tile_of_row == k)
        # the grid: the tile's query cells with the margin around them (what their features read)
        x0, y0 = int(ix[rows[mine]].min()) - margin, int(iy[rows[mine]].min()) - margin
        width, height = int(ix[rows[mine]].max()) + margin + 1 - x0, int(iy[rows[mine]].max()) + margin + 1 - y0
        gx, gy = ix - x0, iy - y0
        inside = np.flatnonzero((gx >= 0) & (gx < width) & (gy >= 0) & (gy < height))
        cell_of = gy[inside] * width + gx[inside]
        zin = z[inside]

        def grid(weights: np.ndarray | None) -> np.ndarray:
            return np.bincount(cell_of, weights, width * height).astype(np.float64).reshape(height, width)

        count, total = grid(None), grid(zin)
        n_ground = cv2.boxFilter(count, cv2.CV_64F, ground_box, normalize=False, borderType=cv2.BORDER_CONSTANT)
        ground = (cv2.boxFilter(total, cv2.CV_64F, ground_box, normalize=False, borderType=cv2.BORDER_CONSTANT)
                  / np.maximum(np.rint(n_ground), 1.0)).reshape(-1)
        raised = grid((zin > ground[cell_of] + min_height).astype(np.float64))
        count, total, squares, raised = (cv2.integral(g, sdepth=cv2.CV_64F)
                                         for g in (count, total, grid(zin * zin), raised))
        cy, cx = iy[rows[mine]] - y0, ix[rows[mine]] - x0
        n_near = _box_sums(count, cy, cx, reach)  # >= 1: the point itself
        mean = _box_sums(total, cy, cx, reach) / n_near
        mean_square = _box_sums(squares, cy, cx, reach) / n_near
        out[mine, 0] = mean
        out[mine, 1] = mean - ground[cy * width + cx]
        out[mine, 2] = np.sqrt(np.maximum(mean_square - mean * mean, 0.0))
        out[mine, 3] = _box_sums(raised, cy, cx, reach) / n_near
    return out


def blob_features(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """(M, 5) float32 :data:`BLOB_NAMES` at the pixels (``rows``, ``cols``) of the (H, W, 3) uint8 RGB
    ``image``; ``window`` odd."""
    planes = colour_planes(image)
    vegetation = vegetation_mask_of(planes).astype(np.uint8)
    _, blobs, stats, _ = cv2.connectedComponentsWithStats(vegetation, connectivity=8, ltype=cv2.CV_32S)
    area = np.log1p(stats[:, cv2.CC_STAT_AREA].astype(np.float64))
    area[0] = 0.0  # label 0: the soil
    height, width = vegetation.shape
    if vegetation.all():  # no soil to measure a distance to
        depth = np.full(vegetation.shape, float(max(height, width)), np.float32)
    else:
        depth = cv2.distanceTransform(vegetation, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    share = vegetation.astype(np.float32)
    scale = cv2.divide(share, planes.divisor)  # 0 on soil (black is soil)
    maps = cv2.merge((share, cv2.multiply(planes.red, scale, dtype=cv2.CV_32F),
                      cv2.multiply(planes.green, scale, dtype=cv2.CV_32F)))
    count, red, green = _window_sums(maps, rows, cols, window).T
    some = count > 0.5
    out = np.empty((rows.size, len(BLOB_NAMES)), np.float32)
    out[:, 0] = area[blobs[rows, cols]]
    out[:, 1] = depth[rows, cols]
    out[:, 2] = count / float(window * window)
    out[:, 3] = np.where(some, red / np.where(some, count, 1.0), 1.0 / 3.0)
    out[:, 4] = np.where(some, green / np.where(some, count, 1.0), 1.0 / 3.0)
    return out


def _window_sums(values: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """(M, C) sums of the (H, W, C) float32 maps ``values`` over the odd ``window`` squares centred on
    (rows, cols), reflected at the borders."""
    sums = cv2.boxFilter(values, -1, (window, window), normalize=False, borderType=cv2.BORDER_REFLECT_101)
    return sums[rows, cols].astype(np.float64)
