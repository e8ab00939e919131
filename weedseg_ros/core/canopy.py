"""Plant-scale features from the top view of a levelled cloud: how tall and how wide the canopy around a point is.

A point's own height says little about its plant: the tip of a large crop leaf lies as low as a small weed,
and one lidar return's height is as uncertain as a seedling is tall.  These features average over discs in
the ground plane, on a grid of ``cell``-sized squares fixed in the cloud's frame (cell
``(floor(x / cell), floor(y / cell))``; a disc holds the cells whose centre lies within its radius of the
query point's cell's centre).  Per query point, over all points in the cells of its discs:

* ``mean``   -- the mean ``z`` within ``radius``: the canopy height of the point's plant and its surroundings;
* ``relief`` -- ``mean`` minus the mean ``z`` within ``ground_radius`` (a wider disc: the plant and the soil
  around it), how much the canopy stands out of its surroundings (ridges and furrows the levelled plane
  does not follow cancel out);
* ``std``    -- the standard deviation of ``z`` within ``radius`` (population);
* ``cover``  -- the fraction of the points within ``radius`` that lie more than ``min_height`` above the mean
  ``z`` within ``ground_radius`` of their own cell: the raised share of the point's surroundings,
  independent of the point density.

The grid is processed in square tiles of ``_TILE`` cells, each with the cells within ``radius +
ground_radius`` around it, so memory is bounded for any cloud extent and a point's features do not depend on
which other points are queried.  Points must be finite (the caller drops the others).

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

from weedseg_ros.core.illumination import vegetation_mask
from weedseg_ros.errors import ConfigError

__all__ = ["BLOB_NAMES", "CANOPY_NAMES", "blob_features", "canopy_features"]

CANOPY_NAMES = ("mean", "relief", "std", "cover")
BLOB_NAMES = ("area", "depth", "cover", "r", "g")
_TILE = 256


def _disc(radius_cells: float) -> np.ndarray:
    """(2r+1, 2r+1) uint8 kernel of the cells whose centre is within ``radius_cells`` of the centre cell."""
    reach = int(math.floor(radius_cells))
    offsets = np.arange(-reach, reach + 1)
    return ((offsets[:, None] ** 2 + offsets[None, :] ** 2) <= radius_cells * radius_cells + 1e-9).astype(np.uint8)


def _disc_sums(grid: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Sum of ``grid`` (float64) over the ``kernel`` disc around every cell, zero outside the grid."""
    return cv2.filter2D(grid, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)


def canopy_features(points: np.ndarray, rows: np.ndarray, *, cell: float, radius: float, ground_radius: float,
                    min_height: float) -> np.ndarray:
    """(M, 4) float32 ``mean``, ``relief``, ``std``, ``cover`` (:data:`CANOPY_NAMES`) of the ``rows`` (an index
    array into ``points``) of the finite (N, 3) ``points``; the discs hold all of them."""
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
    disc = _disc(radius / cell).astype(np.float64)
    ground_disc = _disc(ground_radius / cell).astype(np.float64)
    # the cover of a tile's cells reads the ground of the cells within radius, each from the cells within
    # ground_radius of it: the tile's grid reaches that far around the tile
    margin = disc.shape[0] // 2 + ground_disc.shape[0] // 2
    tile_x, tile_y = ix[rows] // _TILE, iy[rows] // _TILE
    span = int(tile_y.max() - tile_y.min()) + 1
    keys, tile_of_row = np.unique((tile_x - tile_x.min()) * span + (tile_y - tile_y.min()), return_inverse=True)
    tile_of_row = tile_of_row.reshape(-1)
    size = _TILE + 2 * margin
    for k, key in enumerate(keys):
        x0 = int(key // span + tile_x.min()) * _TILE - margin
        y0 = int(key % span + tile_y.min()) * _TILE - margin
        gx, gy = ix - x0, iy - y0
        inside = np.flatnonzero((gx >= 0) & (gx < size) & (gy >= 0) & (gy < size))
        flat = gy[inside] * size + gx[inside]
        zin = z[inside]
        count = np.bincount(flat, minlength=size * size).astype(np.float64).reshape(size, size)
        total = np.bincount(flat, zin, size * size).reshape(size, size)
        squares = np.bincount(flat, zin * zin, size * size).reshape(size, size)
        n_ground = np.rint(_disc_sums(count, ground_disc))  # whole numbers: removes filter2D's (DFT) error
        ground = _disc_sums(total, ground_disc) / np.maximum(n_ground, 1.0)
        raised = np.bincount(flat, zin > ground.reshape(-1)[flat] + min_height, size * size).reshape(size, size)
        mine = np.flatnonzero(tile_of_row == k)
        cells = (iy[rows[mine]] - y0) * size + (ix[rows[mine]] - x0)
        n_disc = np.rint(_disc_sums(count, disc).reshape(-1)[cells])
        mean = _disc_sums(total, disc).reshape(-1)[cells] / n_disc
        mean_square = _disc_sums(squares, disc).reshape(-1)[cells] / n_disc
        out[mine, 0] = mean
        out[mine, 1] = mean - ground.reshape(-1)[cells]
        out[mine, 2] = np.sqrt(np.maximum(mean_square - mean * mean, 0.0))
        out[mine, 3] = np.rint(_disc_sums(raised, disc).reshape(-1)[cells]) / n_disc
    return out


def blob_features(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """(M, 5) float32 :data:`BLOB_NAMES` at the pixels (``rows``, ``cols``) of the (H, W, 3) uint8 RGB
    ``image``; ``window`` odd."""
    vegetation = vegetation_mask(image).astype(np.uint8)
    _, blobs, stats, _ = cv2.connectedComponentsWithStats(vegetation, connectivity=8, ltype=cv2.CV_32S)
    area = np.log1p(stats[:, cv2.CC_STAT_AREA].astype(np.float64))
    area[0] = 0.0  # label 0: the soil
    height, width = vegetation.shape
    if vegetation.all():  # no soil to measure a distance to
        depth = np.full(vegetation.shape, float(max(height, width)), np.float32)
    else:
        depth = cv2.distanceTransform(vegetation, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    channels = image.astype(np.float32)
    total = channels.sum(axis=2)
    scale = np.where(total > 0, 1.0 / np.where(total > 0, total, 1.0), 0.0).astype(np.float32) * vegetation
    maps = (vegetation.astype(np.float32), channels[..., 0] * scale, channels[..., 1] * scale)
    count, red, green = (_window_sums(m, rows, cols, window) for m in maps)
    some = count > 0.5
    out = np.empty((rows.size, len(BLOB_NAMES)), np.float32)
    out[:, 0] = area[blobs[rows, cols]]
    out[:, 1] = depth[rows, cols]
    out[:, 2] = count / float(window * window)
    out[:, 3] = np.where(some, red / np.where(some, count, 1.0), 1.0 / 3.0)
    out[:, 4] = np.where(some, green / np.where(some, count, 1.0), 1.0 / 3.0)
    return out


def _window_sums(values: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """Sums of the float32 map ``values`` over the odd ``window`` squares centred on (rows, cols), reflected."""
    half = window // 2
    padded = cv2.copyMakeBorder(values, half, half, half, half, cv2.BORDER_REFLECT_101)
    sums = cv2.integral(padded, sdepth=cv2.CV_64F)
    bottom, right = rows + window, cols + window
    return sums[bottom, right] - sums[rows, right] - sums[bottom, cols] + sums[rows, cols]
