"""Procedural noise fields (deterministic from a numpy Generator) for terrain, textures and cloud shadows."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["value_noise", "fractal_noise"]


def value_noise(shape: tuple[int, int], scale_cells: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth zero-mean, unit-std float32 noise of ``shape`` with features about ``scale_cells`` cells wide.

    White noise on a coarse lattice (one value per ``scale_cells``) is upsampled with bicubic interpolation,
    which is ~100x cheaper than a wide Gaussian filter on the full grid and has the same look.
    """
    height, width = int(shape[0]), int(shape[1])
    step = max(float(scale_cells), 1.0)
    coarse_h = int(np.ceil(height / step)) + 3
    coarse_w = int(np.ceil(width / step)) + 3
    coarse = rng.standard_normal((coarse_h, coarse_w)).astype(np.float32)
    if step <= 1.0:
        out = coarse[:height, :width].copy()
    else:
        big = cv2.resize(coarse, (int(round(coarse_w * step)), int(round(coarse_h * step))), interpolation=cv2.INTER_CUBIC)
        offset = int(round(step))
        out = np.ascontiguousarray(big[offset: offset + height, offset: offset + width])
    std = float(out.std())
    out -= float(out.mean())
    if std > 0:
        out /= std
    return out


def fractal_noise(
    shape: tuple[int, int], scales_cells: tuple[float, ...], weights: tuple[float, ...], rng: np.random.Generator
) -> np.ndarray:
    """Weighted sum of :func:`value_noise` octaves, normalised to unit std (float32)."""
    total = np.zeros(shape, dtype=np.float32)
    for scale, weight in zip(scales_cells, weights):
        total += np.float32(weight) * value_noise(shape, scale, rng)
    std = float(total.std())
    return total / std if std > 0 else total
