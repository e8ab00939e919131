"""Per-image colour normalisation against a reference, robust to the share of the image that plants cover.

Every method gives (3, 256) uint8 look-up tables, one per RGB channel, applied to the whole image (and to the
cloud's ``rgb`` values):

* ``histogram``      -- CDF matching of the whole image onto the reference histogram of whole training images.
  It assumes every image holds the same mix of soil and plants: where the cover differs, it shifts the plants'
  colours by the cover.
* ``soil_histogram`` -- CDF matching of the image's *soil* pixels onto the reference histogram of the training
  images' soil pixels, between the soil's 5 % and 95 % quantiles; beyond them (plant colours) linear.
* ``soil_balance``   -- per-channel gain (a white balance) that takes the mean colour of the image's soil pixels
  to the reference soil's mean colour.

Soil is what is not vegetation, vegetation being ``ExG = 2g - r - b`` (chromaticities) above the image's Otsu
threshold of ExG (and above 0: a bare-soil image has no vegetation).  When fewer than ``MIN_SOIL_FRACTION``
of the pixels are soil, the whole image stands in for the soil.  The soil's statistics come from a regular
sample of about ``SOIL_SAMPLE_PIXELS`` pixels (the look-up tables are applied to every pixel).
"""

from __future__ import annotations

from typing import Iterable, NamedTuple

import cv2
import numpy as np

from weedseg_ros.errors import ConfigError, ImageFormatError

__all__ = [
    "NORMALISATIONS",
    "SOIL_NORMALISATIONS",
    "MIN_SOIL_FRACTION",
    "SOIL_SAMPLE_PIXELS",
    "ColourPlanes",
    "colour_planes",
    "excess_green",
    "excess_green_of",
    "vegetation_mask",
    "vegetation_mask_of",
    "soil_pixels",
    "channel_histogram",
    "reference_histogram",
    "matching_lut",
    "soil_balance_lut",
    "normalisation_lut",
    "apply_lut",
]

NORMALISATIONS = ("histogram", "soil_histogram", "soil_balance")
SOIL_NORMALISATIONS = ("soil_histogram", "soil_balance")
MIN_SOIL_FRACTION = 0.05
# The soil's statistics are taken from a regular sample of about this many pixels of each image.
SOIL_SAMPLE_PIXELS = 20000
# The soil histogram is matched between these quantiles and extended linearly beyond them.
_SOIL_TAILS = 0.05
# Gains of the soil white balance are kept within [1 / _MAX_GAIN, _MAX_GAIN].
_MAX_GAIN = 4.0


def _rgb(image: object) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8 or array.shape[0] < 1 or array.shape[1] < 1:
        raise ImageFormatError(f"expected an (H, W, 3) uint8 RGB image, got {array.shape} {array.dtype}")
    return array


class ColourPlanes(NamedTuple):
    """The (H, W) uint8 ``red``, ``green``, ``blue`` planes of an RGB image and the float32 ``divisor`` of its
    chromaticities: ``R + G + B`` (exact: whole numbers), 1 where that is 0 (a black pixel)."""

    red: np.ndarray
    green: np.ndarray
    blue: np.ndarray
    divisor: np.ndarray


def colour_planes(image: np.ndarray) -> ColourPlanes:
    """:class:`ColourPlanes` of an (H, W, 3) uint8 RGB image (ImageFormatError otherwise)."""
    red, green, blue = cv2.split(_rgb(image))
    total = cv2.add(cv2.add(red, green, dtype=cv2.CV_32F), blue, dtype=cv2.CV_32F)
    return ColourPlanes(red, green, blue, cv2.max(total, 1.0))


def excess_green(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 ExG = 2g - r - b of the chromaticities (0 for a black pixel), in [-1, 2]."""
    return excess_green_of(colour_planes(image))


def excess_green_of(planes: ColourPlanes) -> np.ndarray:
    """:func:`excess_green` of an image's :class:`ColourPlanes`."""
    red, green, blue, divisor = planes
    excess = cv2.subtract(cv2.add(green, green, dtype=cv2.CV_32F), cv2.add(red, blue, dtype=cv2.CV_32F))
    return cv2.divide(excess, divisor)


def vegetation_mask(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: ExG above its Otsu threshold over the image and above 0."""
    return vegetation_mask_of(colour_planes(image))


def vegetation_mask_of(planes: ColourPlanes) -> np.ndarray:
    """:func:`vegetation_mask` of an image's :class:`ColourPlanes`."""
    exg = excess_green_of(planes)
    scaled = np.clip((exg + 1.0) * (255.0 / 3.0), 0, 255).astype(np.uint8)  # [-1, 2] -> 0..255
    level, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    threshold = max(float(level) * 3.0 / 255.0 - 1.0, 0.0)
    return exg > threshold


def soil_pixels(image: np.ndarray, step: int | None = 1) -> np.ndarray:
    """(M, 3) uint8 colours of the soil pixels of every ``step``-th pixel of every ``step``-th row of the image
    (all of those pixels when soil is under MIN_SOIL_FRACTION of them); ``step=None``: the largest step that
    still keeps ``SOIL_SAMPLE_PIXELS`` pixels."""
    image = _rgb(image)
    if step is None:
        step = max(1, int(np.sqrt(image.shape[0] * image.shape[1] / SOIL_SAMPLE_PIXELS)))
    image = image[::step, ::step]
    soil = ~vegetation_mask(image)
    pixels = image.reshape(-1, 3)
    return pixels[soil.reshape(-1)] if soil.mean() >= MIN_SOIL_FRACTION else pixels


def channel_histogram(pixels: np.ndarray) -> np.ndarray:
    """(3, 256) float64 counts per channel of (M, 3) uint8 colours."""
    pixels = np.asarray(pixels, np.uint8).reshape(-1, 3)
    return np.stack([np.bincount(pixels[:, c], minlength=256) for c in range(3)]).astype(np.float64)


def reference_histogram(images: Iterable[np.ndarray], normalisation: str) -> np.ndarray:
    """The (3, 256) normalised reference of ``normalisation`` over ``images``: their whole pixels for
    ``histogram``, their soil pixels for the soil methods."""
    _check(normalisation)
    counts = np.zeros((3, 256), np.float64)
    n_images = 0
    for image in images:
        image = _rgb(image)
        pixels = soil_pixels(image, None) if normalisation in SOIL_NORMALISATIONS else image.reshape(-1, 3)
        counts += channel_histogram(pixels)
        n_images += 1
    if n_images == 0:
        raise ImageFormatError("no images to compute a colour reference from")
    return counts / counts.sum(axis=1, keepdims=True)


def _check(normalisation: str) -> None:
    if normalisation not in NORMALISATIONS:
        raise ConfigError(f"normalisation {normalisation!r} is not one of {NORMALISATIONS}")


def matching_lut(counts: np.ndarray, reference: np.ndarray, tails: float = 0.0) -> np.ndarray:
    """(3, 256) uint8 CDF matching of per-channel histogram ``counts`` (3, 256) onto ``reference`` (3, 256):
    value v goes to the smallest reference value whose CDF reaches the source CDF at v.

    ``tails`` > 0: only values between the source's ``tails`` and ``1 - tails`` quantiles are matched; beyond
    them the map goes on linearly with the matched part's overall slope (the soil's histogram says nothing
    about the colours of plants, which lie outside it: plain matching would saturate them)."""
    ref_cdf = np.cumsum(reference / reference.sum(axis=1, keepdims=True), axis=1)
    src_cdf = np.cumsum(counts, axis=1) / np.maximum(counts.sum(axis=1, keepdims=True), 1e-12)
    levels = np.arange(256, dtype=np.float64)
    lut = np.empty((3, 256), np.uint8)
    for c in range(3):
        matched = np.searchsorted(ref_cdf[c], src_cdf[c] - 1e-12, side="left").astype(np.float64)
        if tails > 0:
            low = int(np.searchsorted(src_cdf[c], tails))
            high = int(np.searchsorted(src_cdf[c], 1.0 - tails))
            slope = (matched[high] - matched[low]) / (high - low) if high > low else 1.0
            matched = np.where(levels < low, matched[low] + (levels - low) * slope, matched)
            matched = np.where(levels > high, matched[high] + (levels - high) * slope, matched)
        lut[c] = np.clip(np.rint(matched), 0, 255)
    return lut


def soil_balance_lut(soil: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(3, 256) uint8 per-channel gains taking the mean of ``soil`` colours (M, 3) to the reference's mean."""
    levels = np.arange(256, dtype=np.float64)
    target = (reference / reference.sum(axis=1, keepdims=True)) @ levels
    mean = np.asarray(soil, np.float64).reshape(-1, 3).mean(axis=0)
    gain = np.clip(target / np.maximum(mean, 1.0), 1.0 / _MAX_GAIN, _MAX_GAIN)
    return np.clip(np.rint(gain[:, None] * levels[None, :]), 0, 255).astype(np.uint8)


def normalisation_lut(image: np.ndarray, reference: np.ndarray, normalisation: str) -> np.ndarray:
    """(3, 256) uint8 look-up tables normalising ``image`` by ``normalisation`` against ``reference``."""
    _check(normalisation)
    image = _rgb(image)
    if normalisation == "histogram":
        return matching_lut(channel_histogram(image.reshape(-1, 3)), reference)
    soil = soil_pixels(image, None)
    if normalisation == "soil_histogram":
        return matching_lut(channel_histogram(soil), reference, tails=_SOIL_TAILS)
    return soil_balance_lut(soil, reference)


def apply_lut(pixels: np.ndarray, lut: np.ndarray) -> np.ndarray:
    """``pixels`` ((..., 3) uint8 colours: an image or a list) with channel ``c`` mapped through ``lut[c]``
    ((3, 256) uint8, :func:`normalisation_lut`); same shape."""
    pixels = np.ascontiguousarray(pixels, np.uint8)
    table = np.ascontiguousarray(np.asarray(lut, np.uint8).T).reshape(1, 256, 3)
    if pixels.size == 0:  # OpenCV returns no array for an empty one
        return pixels.copy()
    shaped = pixels if pixels.ndim == 3 else pixels.reshape(1, -1, 3)  # an image as it is: the fastest
    return cv2.LUT(shaped, table).reshape(pixels.shape)
