"""Texture features of an image sampled at pixels: the ``gray``, ``hog``, ``fourier``, ``laws`` and ``lbp``
groups of :mod:`weedseg_ros.core.features` (what each measures: its module docstring).

Input: a float32 gray image in [0, 1] and the (row, col) pixels to sample; output: an (N, F) float32 block
per group.  Every group equals the whole-image filtering it describes (cv2.BORDER_REFLECT_101 at the image
borders, for the per-pixel maps and for the windows alike, also for windows wider than the image) sampled at
the pixels asked for.  The per-pixel maps (gradients, LBP codes, Laws responses) are whole-image passes of a
few vectorised operations each; the histograms are reduced per sampled pixel from its gathered window of
reflected pixel indices (bincount), the Fourier spectra per sampled patch (batched FFT); gray and Laws window
means, one map per feature, come from an integral image or a box filter of the map.  A :class:`Workspace`
keeps the whole-image work arrays from one image to the next.
"""

from __future__ import annotations

import functools
import re
from typing import Any, Iterable

import cv2
import numpy as np
import scipy.fft

__all__ = ["Workspace", "gray_features", "hog_features", "fourier_features", "laws_features", "lbp_features",
           "canonical_laws", "is_laws_mask"]

_LAWS_VECTORS = {
    "L": np.array([1, 4, 6, 4, 1], np.float32),  # level
    "E": np.array([-1, -2, 0, 2, 1], np.float32),  # edge
    "S": np.array([-1, 0, 2, 0, -1], np.float32),  # spot
    "R": np.array([1, -4, 6, -4, 1], np.float32),  # ripple
    "W": np.array([-1, 2, 0, -2, 1], np.float32),  # wave
}
_LAWS_MASK = re.compile(r"^([LESRW])5([LESRW])5$")
# A neighbour counts as "not darker" than the centre down to this gray difference (gray in [0, 1]): bilinear
# interpolation of a flat region is not exactly flat in float32, and a zero threshold would turn it into noise.
_LBP_TOLERANCE = 1.0 / 512.0
# A circle sample this close to a whole-pixel offset [px] is read as that pixel (no interpolation).
_LBP_WHOLE_PIXEL = 1e-6
# HOG normaliser floor (gradient energy in gray units per pixel, summed over the window).
_HOG_EPS = 1e-3
# Chunks bound memory for any image size: FFT patches, gathered window pixels (small enough to stay in cache).
_FFT_CHUNK = 256
_WINDOW_CHUNK_SLOTS = 1 << 16
_BORDER = cv2.BORDER_REFLECT_101


def is_laws_mask(mask: object) -> bool:
    """Whether ``mask`` names a Laws 5x5 mask (``L5E5``, ``w5r5``: two of L, E, S, R, W, case-insensitive)."""
    return isinstance(mask, str) and _LAWS_MASK.match(mask.upper()) is not None


def _laws_vectors(mask: str) -> tuple[str, str]:
    """The two vector letters of a Laws mask name (:func:`is_laws_mask`): ``"e5l5"`` -> ``("E", "L")``."""
    a, b = _LAWS_MASK.match(mask.upper()).groups()
    return a, b


def canonical_laws(mask: str) -> str:
    """``E5L5`` and ``L5E5`` name the same symmetric energy: sort the pair in L, E, S, R, W order."""
    a, b = _laws_vectors(mask)
    order = "LESRW"
    first, second = sorted((a, b), key=order.index)
    return f"{first}5{second}5"


class Workspace:
    """Whole-image work arrays kept from one image to the next, so their memory is not allocated (and faulted
    in by the kernel) again for every frame.  Arrays are keyed by a name (or a numbered slot per dtype) and
    their shape; all are dropped when the image shape changes.  Not thread-safe: one per extractor."""

    def __init__(self) -> None:
        self._shape: tuple[int, ...] | None = None
        self._arrays: dict[tuple[object, tuple[int, ...], str], np.ndarray] = {}

    def array(self, name: object, shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        """The work array ``name`` of that shape and dtype (contents undefined)."""
        key = (name, tuple(shape), np.dtype(dtype).str)
        found = self._arrays.get(key)
        if found is None:
            found = self._arrays[key] = np.empty(shape, dtype)
        return found

    def maps(self, shape: tuple[int, ...], dtype: Any, count: int) -> list[np.ndarray]:
        """``count`` distinct work arrays (slots 0..count-1 of ``dtype``, shared by the groups in turn)."""
        return [self.array(("slot", k), shape, dtype) for k in range(count)]

    def start(self, shape: tuple[int, ...]) -> "Workspace":
        """Begin an image of ``shape``: a new shape drops the arrays of the previous one."""
        if shape != self._shape:
            self._arrays.clear()
            self._shape = shape
        return self


def _reflect(index: np.ndarray, size: int) -> np.ndarray:
    """Integer positions mapped into ``0..size-1`` as BORDER_REFLECT_101 does (repeatedly: period 2 (size - 1))."""
    if size == 1:
        return np.zeros_like(index)
    last = size - 1
    if index.size and (index.min() < -last or index.max() > 2 * last):  # reflected more than once
        index = np.mod(index, 2 * last)
    return last - np.abs(last - np.abs(index))


def _window_index(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, ...], window: int) -> np.ndarray:
    """(N, window^2) flat indices of the pixels of the odd ``window`` centred on each (row, col), reflected."""
    height, width = shape[:2]
    offsets = np.arange(window) - window // 2
    window_rows = _reflect(rows[:, None] + offsets, height)
    window_cols = _reflect(cols[:, None] + offsets, width)
    return (window_rows[:, :, None] * width + window_cols[:, None, :]).reshape(rows.size, window * window)


def _window_parts(n: int, window: int) -> Iterable[slice]:
    """Slices of ``n`` samples, each part gathering at most about _WINDOW_CHUNK_SLOTS window pixels."""
    step = max(1, _WINDOW_CHUNK_SLOTS // (window * window))
    return (slice(start, min(n, start + step)) for start in range(0, n, step))


def _window_histogram(
    labels: np.ndarray, weights: list[np.ndarray | None], bins: int, rows: np.ndarray, cols: np.ndarray, window: int
) -> list[np.ndarray]:
    """Per weight map (None = 1): (N, bins) float64 window means of the weight per bin, every pixel of a
    sample's window adding its weight to the bin (0..bins-1) its label names (maps of the image's shape)."""
    flat_labels = labels.reshape(-1)
    flat_weights = [None if w is None else w.reshape(-1) for w in weights]
    out = [np.empty((rows.size, bins), np.float64) for _ in weights]
    for part in _window_parts(rows.size, window):
        index = _window_index(rows[part], cols[part], labels.shape, window)
        count = index.shape[0]
        keys = (np.arange(0, count * bins, bins)[:, None] + flat_labels[index]).reshape(-1)
        for histogram, flat in zip(out, flat_weights):
            sums = np.bincount(keys, None if flat is None else flat[index].reshape(-1), count * bins)
            histogram[part] = sums.reshape(count, bins)
    return [histogram / (window * window) for histogram in out]


def _window_sums(integral: np.ndarray, rows: np.ndarray, cols: np.ndarray, window: int) -> np.ndarray:
    """Window sums at (rows, cols) from the integral image of the map padded by window // 2 on every side."""
    bottom, right = rows + window, cols + window
    return integral[bottom, right] - integral[rows, right] - integral[bottom, cols] + integral[rows, cols]


def gray_features(
    gray: np.ndarray, window: int, rows: np.ndarray, cols: np.ndarray, work: Workspace | None = None
) -> np.ndarray:
    """Window mean and (population) variance of the gray value."""
    work = Workspace() if work is None else work
    half = window // 2
    height, width = gray.shape
    reflected = work.array("reflected", (height + 2 * half, width + 2 * half), np.float32)
    cv2.copyMakeBorder(gray, half, half, half, half, _BORDER, dst=reflected)
    table_shape = (height + 2 * half + 1, width + 2 * half + 1)
    sums, squares = work.array("sums", table_shape, np.float64), work.array("squares", table_shape, np.float64)
    cv2.integral2(reflected, sums, squares, sdepth=cv2.CV_64F, sqdepth=cv2.CV_64F)
    mean = _window_sums(sums, rows, cols, window) / (window * window)
    mean_sq = _window_sums(squares, rows, cols, window) / (window * window)
    return np.column_stack([mean, np.maximum(mean_sq - mean * mean, 0.0)]).astype(np.float32)


def hog_features(
    gray: np.ndarray, window: int, bins: int, rows: np.ndarray, cols: np.ndarray, work: Workspace | None = None
) -> np.ndarray:
    """Orientation histogram: gradient magnitude split linearly between the two nearest of ``bins`` over [0, pi).

    The bin position of a gradient is ``angle / (pi / bins) - 1/2`` modulo ``bins`` (bin centres at
    ``(b + 1/2) pi / bins``); the split is continuous in the position, so bin edges are no special case.
    """
    work = Workspace() if work is None else work
    gx, gy, magnitude, position = work.maps(gray.shape, np.float32, 4)
    cv2.Sobel(gray, cv2.CV_32F, 1, 0, dst=gx, ksize=1, borderType=_BORDER)
    cv2.Sobel(gray, cv2.CV_32F, 0, 1, dst=gy, ksize=1, borderType=_BORDER)
    np.multiply(gx, gx, out=magnitude)
    magnitude += np.multiply(gy, gy, out=position)
    np.sqrt(magnitude, out=magnitude)  # (not cv2.magnitude: its result depends on the buffers' alignment)
    np.arctan2(gy, gx, out=position)  # [-pi, pi]
    position *= np.float32(bins / np.pi)
    position -= np.float32(0.5)  # in [-bins - 1/2, bins - 1/2]
    below = np.floor(position, out=gx)
    at_next = np.multiply(magnitude, np.subtract(position, below, out=position), out=position)  # the next bin's share
    at_lower = np.subtract(magnitude, at_next, out=magnitude)
    below += np.float32(bins + 1)  # 0..2 bins
    offset, lower = work.maps(gray.shape, np.uint8, 2)
    offset[...] = below
    cv2.LUT(offset, _hog_bin_table(bins), dst=lower)  # (below - bins - 1) mod bins
    hist_lower, hist_next = _window_histogram(lower, [at_lower, at_next], bins, rows, cols, window)
    hist = hist_lower + np.roll(hist_next, 1, axis=1)
    norm = np.sqrt(np.sum(hist * hist, axis=1, keepdims=True) + _HOG_EPS**2)
    return (hist / norm).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _hog_bin_table(bins: int) -> np.ndarray:
    """cv2.LUT table: offset floor position 0..2 bins -> its bin (floor - bins - 1) mod bins."""
    table = np.mod(np.arange(256) - bins - 1, bins).astype(np.uint8)
    table.setflags(write=False)
    return table


def _fourier_ring_weights(window: int, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Ring index of every rfft2 coefficient (-1 for DC) and the half-spectrum multiplicity weights."""
    fy = np.fft.fftfreq(window)[:, None]
    fx = np.fft.rfftfreq(window)[None, :]
    radius = np.sqrt(fx**2 + fy**2)
    ring = np.minimum((radius / 0.5 * bins).astype(np.int64), bins - 1)
    ring[0, 0] = -1
    weights = np.full(radius.shape, 2.0)
    weights[:, 0] = 1.0
    if window % 2 == 0:
        weights[:, -1] = 1.0
    return ring, weights


@functools.lru_cache(maxsize=8)
def _fourier_rings(window: int, bins: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ring projection of the rfft2 power: coefficient order (sorted by ring, DC left out), their
    multiplicity weights in that order, the first position of each non-empty ring and those rings."""
    ring, weights = _fourier_ring_weights(window, bins)
    ring, weights = ring.reshape(-1), weights.reshape(-1)
    order = np.flatnonzero(ring >= 0)
    order = order[np.argsort(ring[order], kind="stable")]
    present, starts = np.unique(ring[order], return_index=True)
    arrays = (order, weights[order], starts, present)
    for array in arrays:
        array.setflags(write=False)
    return arrays


def fourier_features(
    gray: np.ndarray, window: int, bins: int, rows: np.ndarray, cols: np.ndarray, work: Workspace | None = None
) -> np.ndarray:
    """Share of the patch's spectral energy in each radial frequency ring (all 0 for a flat patch)."""
    work = Workspace() if work is None else work
    before, after = window // 2, window - 1 - window // 2
    height, width = gray.shape
    padded = work.array("reflected", (height + window - 1, width + window - 1), np.float32)
    cv2.copyMakeBorder(gray, before, after, before, after, _BORDER, dst=padded)
    patches_view = np.lib.stride_tricks.sliding_window_view(padded, (window, window))
    hann = np.outer(np.hanning(window), np.hanning(window)).astype(np.float32)
    order, weights, starts, present = _fourier_rings(window, bins)
    out = np.empty((rows.size, bins), np.float32)
    for start in range(0, rows.size, _FFT_CHUNK):
        stop = min(rows.size, start + _FFT_CHUNK)
        patches = patches_view[rows[start:stop], cols[start:stop]]  # a float32 copy
        patches -= patches.mean(axis=(1, 2), keepdims=True)
        patches *= hann
        spectrum = scipy.fft.rfft2(patches, workers=1).reshape(stop - start, -1)[:, order]
        power = spectrum.real * spectrum.real + spectrum.imag * spectrum.imag
        energy = np.zeros((stop - start, bins), np.float64)
        energy[:, present] = np.add.reduceat(power * weights, starts, axis=1)  # in a fixed order per patch
        total = energy.sum(axis=1, keepdims=True)
        out[start:stop] = np.where(total > 1e-12, energy / np.where(total > 1e-12, total, 1.0), 0.0)
    return out


def laws_features(
    gray: np.ndarray,
    window: int,
    masks: tuple[str, ...],
    rows: np.ndarray,
    cols: np.ndarray,
    work: Workspace | None = None,
) -> np.ndarray:
    """Laws' texture energy: mean-removed image, 5x5 separable masks, windowed mean of |response| (the mean
    of the XY and YX masks' energies, as one window mean of the sum of their |responses|)."""
    work = Workspace() if work is None else work
    detail, response, energy, mean = work.maps(gray.shape, np.float32, 4)
    cv2.boxFilter(gray, cv2.CV_32F, (window, window), dst=mean, normalize=True, borderType=_BORDER)
    np.subtract(gray, mean, out=detail)
    out = np.empty((rows.size, len(masks)), np.float32)
    for m, mask in enumerate(masks):
        a, b = _laws_vectors(mask)
        pairs = sorted({(a, b), (b, a)})
        for p, (horizontal, vertical) in enumerate(pairs):
            target = energy if p == 0 else response
            cv2.sepFilter2D(detail, cv2.CV_32F, _LAWS_VECTORS[horizontal], _LAWS_VECTORS[vertical],
                            dst=target, borderType=_BORDER)
            np.abs(target, out=target)
            if p:
                energy += response
        cv2.boxFilter(energy, cv2.CV_32F, (window, window), dst=mean, normalize=True, borderType=_BORDER)
        out[:, m] = mean[rows, cols] / len(pairs)
    return out


def _lbp_codes(gray: np.ndarray, radius: float, points: int, work: Workspace) -> np.ndarray:
    """Rotation-invariant uniform LBP code of every pixel (0..P = number of set bits, P+1 = non-uniform).

    Neighbour ``p`` is ``gray`` bilinearly interpolated (cv2.remap) at the offset ``radius (cos, -sin)`` of
    angle ``2 pi p / P``; an offset within 1e-6 px of whole pixels in both axes (the axis points: cos(pi/2) is
    6e-17) is taken as that shift of the reflected image.  On gray levels k / 255 the two differ by far less
    than the distance of any neighbour to the threshold, so the codes are those of bilinear sampling.
    """
    height, width = gray.shape
    margin = int(np.ceil(radius))
    reflected = work.array("reflected", (height + 2 * margin, width + 2 * margin), np.float32)
    cv2.copyMakeBorder(gray, margin, margin, margin, margin, _BORDER, dst=reflected)
    grid_x = np.arange(width, dtype=np.float32)
    grid_y = np.arange(height, dtype=np.float32)[:, None]
    map_x, map_y, sampled, threshold = work.maps(gray.shape, np.float32, 4)
    np.subtract(gray, _LBP_TOLERANCE, out=threshold)
    ones, transitions, spare, codes = work.maps(gray.shape, np.uint8, 4)
    ones.fill(0)
    transitions.fill(0)
    bit, previous, first, changed = work.maps(gray.shape, bool, 4)
    for p, angle in enumerate(2.0 * np.pi * np.arange(points) / points):
        dx, dy = np.float32(radius * np.cos(angle)), np.float32(radius * np.sin(angle))
        shift_x, shift_y = int(np.rint(dx)), int(np.rint(dy))
        if abs(dx - shift_x) <= _LBP_WHOLE_PIXEL and abs(dy - shift_y) <= _LBP_WHOLE_PIXEL:
            top, left = margin - shift_y, margin + shift_x
            neighbour = reflected[top : top + height, left : left + width]
        else:
            np.add(grid_x, dx, out=map_x)
            np.subtract(grid_y, dy, out=map_y)
            neighbour = cv2.remap(gray, map_x, map_y, cv2.INTER_LINEAR, dst=sampled, borderMode=_BORDER)
        np.greater_equal(neighbour, threshold, out=bit)
        ones += bit
        if p == 0:
            first[...] = bit
        else:
            np.not_equal(bit, previous, out=changed)
            transitions += changed
        bit, previous = previous, bit
    np.not_equal(previous, first, out=changed)
    transitions += changed
    non_uniform = np.greater(transitions, 2, out=changed)
    np.multiply(np.subtract(np.uint8(points + 1), ones, out=spare), non_uniform, out=spare)
    return np.add(ones, spare, out=codes)


def lbp_features(
    gray: np.ndarray,
    window: int,
    radius: float,
    points: int,
    rows: np.ndarray,
    cols: np.ndarray,
    work: Workspace | None = None,
) -> np.ndarray:
    """Histogram of rotation-invariant uniform LBP codes (0..P = number of set bits, P+1 = non-uniform)."""
    codes = _lbp_codes(gray, radius, points, Workspace() if work is None else work)
    return _window_histogram(codes, [None], points + 2, rows, cols, window)[0].astype(np.float32)
