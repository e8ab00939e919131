"""The classes drawn into the camera image."""

from __future__ import annotations

import numpy as np

from weedseg_ros.core.labels import CLASS_COLOURS, NO_LABEL

__all__ = ["class_colour_table", "draw_overlay"]


def class_colour_table() -> np.ndarray:
    """(256, 3) uint8 RGB per class code (unknown codes: the NO_LABEL colour)."""
    table = np.empty((256, 3), np.uint8)
    fallback = CLASS_COLOURS[NO_LABEL]
    table[:] = [(fallback >> 16) & 0xFF, (fallback >> 8) & 0xFF, fallback & 0xFF]
    for code, colour in CLASS_COLOURS.items():
        table[code] = [(colour >> 16) & 0xFF, (colour >> 8) & 0xFF, colour & 0xFF]
    return table


def draw_overlay(image: np.ndarray, u: np.ndarray, v: np.ndarray, visible: np.ndarray, labels: np.ndarray,
                 radius: int, colours: np.ndarray | None = None) -> np.ndarray:
    """``image`` with a (2r+1)-pixel square per visible point in its class colour (pixel centres at integers)."""
    colours_table = class_colour_table() if colours is None else colours
    out = np.array(image, copy=True)
    height, width = out.shape[:2]
    ok = np.asarray(visible, bool) & np.isfinite(u) & np.isfinite(v)
    cols = np.floor(u[ok] + 0.5).astype(np.int64)
    rows = np.floor(v[ok] + 0.5).astype(np.int64)
    point_colours = colours_table[labels[ok]]
    offsets = np.arange(-radius, radius + 1)
    square = offsets.size * offsets.size  # pixels per point (explicit: reshape(0, -1) is ambiguous)
    rows = (rows[:, None, None] + offsets[None, :, None]).repeat(offsets.size, axis=2).reshape(rows.size, square)
    cols = (cols[:, None, None] + offsets[None, None, :]).repeat(offsets.size, axis=1).reshape(cols.size, square)
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    point = np.nonzero(inside)[0]
    out[rows[inside], cols[inside]] = point_colours[point]
    return out
