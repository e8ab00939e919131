"""Per-point features for crop / weed / soil classification: range, colour and texture groups.

Input: a levelled cloud in odom (``z`` = height over the local ground) with fields ``x, y, z, intensity``,
``rgb`` (FLOAT32 holding packed ``0x00RRGGBB``; NaN = no colour), ``u, v`` (FLOAT32 pixel coordinates in the
RGB image, pixel centres at integers; NaN = not in the image) and optionally ``visible`` (0 = occluded).
Output: the same cloud with one FLOAT32 field per feature, named ``f_<group>_<name>``.

Groups (paper 000 section 2.3, paper 001 section IV-C):

* ``range`` -- height ``z``; std of ``z`` in the k-NN neighbourhood; ``|n_z|`` of the least-squares normal
  and curvature ``sigma = l0 / (l0 + l1 + l2)`` of the neighbourhood covariance (paper 001 eq. 4-5);
  lidar intensity.  (Neighbours along a single scan line are collinear: their normal is undefined and
  ``|n_z|`` arbitrary -- compute range features on the integrated cloud, where lines overlap.)
* ``canopy`` -- plant scale from the cloud's top view: mean height, relief over the wider surroundings,
  height spread and raised cover within ``canopy_radius`` in the ground plane (:mod:`weedseg_ros.core.canopy`;
  the whole cloud is the neighbourhood, as for ``range``).
* ``colour`` -- after normalising the image's colours against a reference histogram (computed from the
  training images and stored with the model; ``normalisation`` says how, see :mod:`weedseg_ros.core.illumination`:
  a soil white balance by default): chromaticities ``r, g, b = R/(R+G+B), ...`` (1/3 each for a
  black pixel), ``ExG = 2g - r - b``, ``TGI = G - 0.39 R - 0.61 B`` and ``VARI = (G - R) / (G + R - B)``
  on channels scaled to [0, 1].  VARI guard: where ``|G + R - B| < vari_min_denominator`` VARI is 0 (no
  usable signal), elsewhere it is clipped to ``+-vari_limit`` (near-zero denominators explode).
* texture, in a window around each point's pixel of the matched gray image: ``gray`` (mean, variance),
  ``hog`` (L2-normalised histogram of gradient orientation energy: the magnitude of the central-difference
  gradient split linearly between the two nearest of ``hog_bins`` orientation bins over [0, pi)),
  ``fourier`` (distribution of the Hann-windowed, mean-removed patch's spectral energy over radial frequency
  rings), ``laws`` (Laws' texture energy of 5x5 masks of the image minus its window mean, symmetric pairs
  averaged for rotation invariance), ``lbp`` (histogram of rotation-invariant uniform local binary patterns,
  circle samples bilinearly interpolated; a sample within 1e-6 px of a whole-pixel offset, as the axis
  samples of radius 1, is read as that pixel).  ``texture`` selects all five.  Contract: each group equals
  filtering the whole image and sampling at the points' pixels, to float32 rounding
  (:mod:`weedseg_ros.core.texture` computes them).
* ``blob`` -- plant scale in the (normalised) image: size of the vegetation blob at the point's pixel, the
  pixel's distance to the soil, and the vegetation cover and mean vegetation chromaticities of the
  ``blob_window`` around it (:func:`weedseg_ros.core.canopy.blob_features`).

Missing values: a feature that cannot be computed is NaN -- colour and texture for points without a pixel
(``u``/``v`` NaN or outside the image, ``visible`` 0, ``rgb`` NaN), range shape features for points with
non-finite coordinates or fewer than 3 neighbours within ``radius``.  The classifiers map any row holding a
NaN to ``UNKNOWN`` with confidence 0 and training drops such rows, so a NaN never becomes a guess.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Mapping

import cv2
import numpy as np

from weedseg_ros.core.canopy import BLOB_NAMES, CANOPY_NAMES, blob_features, canopy_features
from weedseg_ros.core.cloud import with_fields, xyz
from weedseg_ros.core.colour import unpack_rgb
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.illumination import apply_lut, matching_lut, normalisation_lut, reference_histogram
from weedseg_ros.core.neighbours import NeighbourIndex
from weedseg_ros.core.texture import (Workspace, canonical_laws, fourier_features, gray_features, hog_features,
                                     is_laws_mask, laws_features, lbp_features)
from weedseg_ros.errors import ConfigError, ImageFormatError, PointCloudFormatError

__all__ = [
    "FeatureConfig",
    "FeatureExtractor",
    "ALL_GROUPS",
    "TEXTURE_GROUPS",
    "IMAGE_GROUPS",
    "colour_histogram",
    "histogram_matching_lut",
    "features_from_cloud",
    "feature_config_to_dict",
    "feature_config_from_dict",
    "upgrade_feature_dict",
    "NORMALISATION_CHOICES",
    "feature_group",
]

TEXTURE_GROUPS = ("gray", "hog", "fourier", "laws", "lbp")
#: FeatureConfig.normalisation values: no normalisation, or one of core.illumination's methods (the order in
#: which train-images tries them).
NORMALISATION_CHOICES = ("none", "soil_balance", "soil_histogram", "histogram")
#: Groups computed from the image (``texture`` names the first five only).
IMAGE_GROUPS = TEXTURE_GROUPS + ("blob",)
ALL_GROUPS = ("range", "canopy", "colour") + IMAGE_GROUPS
_GROUP_ALIASES = {"texture": TEXTURE_GROUPS}
RANGE_NAMES = ("height", "z_std", "normal_z", "curvature", "intensity")
COLOUR_NAMES = ("r", "g", "b", "exg", "tgi", "vari")
GRAY_NAMES = ("mean", "var")
# Chunks bound memory for any cloud size: k-NN neighbour slots.
_RANGE_CHUNK_SLOTS = 1 << 20


def _odd(name: str, value: int) -> None:
    if value % 2 == 0:
        raise ConfigError(f"FeatureConfig.{name}={value} must be odd (the window is centred on the pixel)")


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
    """Which features to compute and their neighbourhood / window parameters."""

    groups: tuple = param(
        ("range", "canopy", "colour", "gray", "laws", "lbp", "blob"),
        "feature groups: range, canopy, colour, texture (= gray, hog, fourier, laws, lbp) or single texture groups, blob",
    )
    k_neighbours: int = param(16, "k of the k-NN neighbourhood for z std, normal and curvature", min=3, max=512)
    radius: float = param(0.0, "neighbours farther than this are ignored [m]; 0 = no limit", min=0.0, max=10.0)
    canopy_cell: float = param(0.01, "cell of the canopy group's top-view grid [m]", min=0.002, max=0.2)
    canopy_radius: float = param(0.08, "canopy mean, spread and cover are taken within this distance in the ground plane [m]",
                                 min=0.0, max=1.0)
    canopy_ground_radius: float = param(
        0.25, "canopy relief and cover compare with the mean height within this distance in the ground plane [m]",
        min=0.0, max=2.0)
    canopy_min_height: float = param(
        0.03, "a point counts as raised (canopy cover) this far above the mean height around it [m]", min=0.0, max=1.0)
    gray_window: int = param(15, "window of gray mean/variance [px, odd]", min=3, max=127)
    hog_window: int = param(15, "window of the orientation histogram [px, odd]", min=3, max=127)
    hog_bins: int = param(8, "orientation bins over [0, pi)", min=2, max=36)
    fourier_window: int = param(16, "patch size of the Fourier histogram [px]", min=4, max=256)
    fourier_bins: int = param(6, "radial frequency rings of the Fourier histogram", min=1, max=32)
    laws_window: int = param(15, "window of Laws' texture energy (and of its mean removal) [px, odd]", min=5, max=127)
    laws_masks: tuple = param(
        ("L5E5", "E5S5", "E5E5", "S5S5", "R5R5", "L5S5", "L5R5", "E5R5", "S5R5"),
        "Laws masks as pairs of L5/E5/S5/R5/W5; XY and YX energies are averaged",
    )
    blob_window: int = param(41, "window of the blob group's vegetation cover and colour [px, odd]", min=3, max=255)
    lbp_window: int = param(15, "window of the LBP histogram [px, odd]", min=3, max=127)
    lbp_radius: float = param(1.0, "LBP circle radius [px]", min=1.0, max=8.0)
    lbp_points: int = param(8, "LBP sampling points on the circle (P+2 uniform codes)", min=4, max=24)
    normalisation: str = param(
        "soil_balance", "colour normalisation against the model's colour reference: soil_balance (white balance on "
        "the soil pixels), soil_histogram (the soil pixels' histogram matched to the reference soil's), histogram "
        "(the whole image's histogram matched: shifts the plants' colours with their cover) or none (images as "
        "they are)", choices=NORMALISATION_CHOICES)
    vari_min_denominator: float = param(
        0.02, "VARI is 0 where |G + R - B| (channels in [0, 1]) is below this", min=1e-6, max=1.0
    )
    vari_limit: float = param(5.0, "VARI is clipped to +-this", min=0.1, max=1000.0)

    def __post_init__(self) -> None:
        validate(self)
        allowed = set(ALL_GROUPS) | set(_GROUP_ALIASES)
        if not self.groups:
            raise ConfigError("FeatureConfig.groups is empty")
        bad = [g for g in self.groups if g not in allowed]
        if bad:
            raise ConfigError(f"FeatureConfig.groups: unknown group(s) {bad}; allowed {sorted(allowed)}")
        for name in ("gray_window", "hog_window", "laws_window", "lbp_window", "blob_window"):
            _odd(name, getattr(self, name))
        bad_masks = [m for m in self.laws_masks if not is_laws_mask(m)]
        if bad_masks:
            raise ConfigError(f"FeatureConfig.laws_masks: {bad_masks} are not like 'E5S5' (L/E/S/R/W)")
        canonical = [canonical_laws(m) for m in self.laws_masks]
        if len(set(canonical)) != len(canonical):
            raise ConfigError(f"FeatureConfig.laws_masks {list(self.laws_masks)} repeats a (symmetric) mask")

    @property
    def resolved_groups(self) -> tuple[str, ...]:
        """The selected groups, ``texture`` expanded, in the canonical order of :data:`ALL_GROUPS`."""
        chosen = set()
        for group in self.groups:
            chosen.update(_GROUP_ALIASES.get(group, (group,)))
        return tuple(g for g in ALL_GROUPS if g in chosen)


def feature_group(name: str) -> str:
    """The group of a feature name ``f_<group>_<name>`` (e.g. ``f_hog_3`` -> ``hog``)."""
    parts = name.split("_")
    if len(parts) < 3 or parts[0] != "f" or parts[1] not in ALL_GROUPS:
        raise ConfigError(f"{name!r} is not a feature name f_<group>_<name>")
    return parts[1]


def feature_config_to_dict(config: FeatureConfig) -> dict[str, Any]:
    """Plain-JSON form of a config (tuples as lists), as stored in the model file."""
    return {f.name: list(v) if isinstance(v := getattr(config, f.name), tuple) else v for f in dataclasses.fields(config)}


def upgrade_feature_dict(values: Mapping[str, Any]) -> dict[str, Any]:
    """Feature settings as recorded by older model files, in today's fields (other keys unchanged).

    ``histogram_matching`` (a switch that came before ``normalisation``) is folded into ``normalisation``:
    ``false`` is ``none``, ``true`` keeps the recorded ``normalisation`` (none recorded:
    :func:`feature_config_from_dict` reads it as ``histogram``, the only method there was)."""
    values = dict(values)
    if not values.pop("histogram_matching", True):
        values["normalisation"] = "none"
    return values


def feature_config_from_dict(values: Mapping[str, Any]) -> FeatureConfig:
    """Inverse of :func:`feature_config_to_dict`; unknown keys raise :class:`ConfigError`."""
    values = upgrade_feature_dict(values)
    known = {f.name for f in dataclasses.fields(FeatureConfig)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"unknown FeatureConfig field(s) {unknown}")
    if "normalisation" not in values:  # recorded before there was a choice: whole-image histogram matching
        values = dict(values, normalisation="histogram")
    return FeatureConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


# ----------------------------------------------------------------------------------------------- colour


def _check_rgb_image(image: object) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8 or array.shape[0] < 1 or array.shape[1] < 1:
        raise ImageFormatError(f"expected an (H, W, 3) uint8 RGB image, got {array.shape} {array.dtype}")
    return array


def colour_histogram(images: Iterable[np.ndarray]) -> np.ndarray:
    """Per-channel normalised histogram (3, 256) over all pixels of ``images`` (the colour reference)."""
    counts = np.zeros((3, 256), np.float64)
    n_images = 0
    for image in images:
        image = _check_rgb_image(image)
        for c in range(3):
            counts[c] += np.bincount(image[..., c].reshape(-1), minlength=256)
        n_images += 1
    if n_images == 0:
        raise ImageFormatError("no images to compute a colour reference from")
    return counts / counts.sum(axis=1, keepdims=True)


def _check_reference(reference: object) -> np.ndarray:
    ref = np.asarray(reference, dtype=np.float64)
    if ref.shape != (3, 256) or not np.all(np.isfinite(ref)) or np.any(ref < 0) or np.any(ref.sum(axis=1) <= 0):
        raise ConfigError(f"colour reference must be a non-negative (3, 256) histogram, got shape {ref.shape}")
    return ref / ref.sum(axis=1, keepdims=True)


def histogram_matching_lut(image: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(3, 256) uint8 look-up tables mapping each channel of ``image`` onto the reference histogram.

    Classic CDF matching: value v goes to the smallest reference value whose CDF reaches CDF_image(v).
    """
    image = _check_rgb_image(image)
    counts = np.stack([np.bincount(image[..., c].reshape(-1), minlength=256) for c in range(3)]).astype(np.float64)
    return matching_lut(counts, _check_reference(reference))


def colour_features(rgb: np.ndarray, vari_min_denominator: float, vari_limit: float) -> np.ndarray:
    """(N, 6) float32 r, g, b chromaticities, ExG, TGI, VARI from (N, 3) RGB values in 0..255."""
    channels = np.asarray(rgb, np.float64) / 255.0
    red, green, blue = channels[:, 0], channels[:, 1], channels[:, 2]
    total = red + green + blue
    safe_total = np.where(total > 0, total, 1.0)
    chroma = np.where(total[:, None] > 0, channels / safe_total[:, None], 1.0 / 3.0)
    exg = 2.0 * chroma[:, 1] - chroma[:, 0] - chroma[:, 2]
    tgi = green - 0.39 * red - 0.61 * blue
    denominator = green + red - blue
    usable = np.abs(denominator) >= vari_min_denominator
    vari = np.where(usable, (green - red) / np.where(usable, denominator, 1.0), 0.0)
    vari = np.clip(vari, -vari_limit, vari_limit)
    return np.column_stack([chroma, exg, tgi, vari]).astype(np.float32)


# ------------------------------------------------------------------------------------------------ range


def range_shape_features(points: np.ndarray, k: int, radius: float, query: np.ndarray | None = None) -> np.ndarray:
    """(M, 3) float32 z std, |n_z|, curvature of the k-NN neighbourhoods of the ``query`` points.

    ``points`` (N, 3) must be finite (the caller drops the others); the neighbourhoods are taken among all of
    them, the point itself included.  ``query`` selects the points whose features are returned, as an index
    array or a boolean mask over ``points`` (default: all, M = N).  With ``radius`` > 0 only neighbours closer
    than ``radius`` count.  Per neighbourhood (population covariance C, eigenvalues l0 <= l1 <= l2): z std =
    sqrt(C_zz); |n_z| of the l0 eigenvector (the least-squares normal); curvature l0 / (l0 + l1 + l2).  NaN
    for fewer than 3 neighbours or C = 0 (all neighbours at one place).  Where l0 = l1 (a line of points) the
    normal is not defined and |n_z| is that of one normal to the line, chosen deterministically.
    """
    points = np.asarray(points, np.float64)
    n = points.shape[0]
    rows = _query_rows(query, n)
    out = np.full((rows.size, 3), np.nan, np.float32)
    if n < 3 or rows.size == 0:
        return out
    index = NeighbourIndex(points)
    chunk = max(1, _RANGE_CHUNK_SLOTS // k)
    for start in range(0, rows.size, chunk):
        part = rows[start : start + chunk]
        out[start : start + part.size] = _shape_features(points, part, index.query(part, min(k, n), radius))
    return out


def _shape_features(points: np.ndarray, rows: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(M, 3) z std, |n_z|, curvature of ``rows`` from their neighbour indices (M, k) (N = no neighbour)."""
    n = points.shape[0]
    out = np.empty((rows.size, 3), np.float32)
    valid = neighbours < n
    count = np.count_nonzero(valid, axis=1)
    # neighbour offsets from the query point (small numbers: no cancellation in the second moments)
    complete = bool(np.all(valid))
    safe = neighbours if complete else np.where(valid, neighbours, 0)
    offsets = np.empty(neighbours.shape + (3,))
    for axis in range(3):
        column = np.ascontiguousarray(points[:, axis])
        offsets[:, :, axis] = np.take(column, safe) - column[rows][:, None]
    if not complete:
        offsets[~valid] = 0.0  # absent neighbours add nothing to the sums
    weight = 1.0 / np.maximum(count, 1)
    mean = (offsets.transpose(0, 2, 1) @ np.ones((neighbours.shape[1], 1)))[:, :, 0] * weight[:, None]
    cov = (offsets.transpose(0, 2, 1) @ offsets) * weight[:, None, None] - mean[:, :, None] * mean[:, None, :]
    smallest, total, normal_z = _smallest_eigen(cov)
    enough = (count >= 3) & (total > 0)
    out[:, 0] = np.sqrt(np.maximum(cov[:, 2, 2], 0.0))
    out[:, 1] = normal_z
    out[:, 2] = smallest / np.where(total > 0, total, 1.0)
    out[~enough] = np.nan
    return out


def _query_rows(query: np.ndarray | None, n: int) -> np.ndarray:
    """Index array of a ``query`` given as indices or a boolean mask over ``n`` rows (None = all)."""
    if query is None:
        return np.arange(n)
    query = np.asarray(query)
    if query.dtype == bool:
        if query.shape != (n,):
            raise PointCloudFormatError(f"row mask of shape {query.shape} for {n} points")
        return np.flatnonzero(query)
    if query.dtype.kind not in "iu" or query.ndim != 1:
        raise PointCloudFormatError(
            f"rows must be a 1-D index array or a boolean mask, got {query.dtype} {query.shape}"
        )
    rows = query.astype(np.int64)
    if rows.size and (rows.min() < -n or rows.max() >= n):
        raise PointCloudFormatError(f"row index out of range for {n} points")
    return np.where(rows < 0, rows + n, rows)


def _smallest_eigen(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smallest eigenvalue, trace and |z| of the smallest eigenvector of symmetric 3x3 matrices (M, 3, 3).

    Eigenvalues in closed form (trigonometric solution of the characteristic cubic); the eigenvector is the
    largest cross product of two rows of C - l0 I, which are orthogonal to it.
    """
    a00, a11, a22 = cov[:, 0, 0], cov[:, 1, 1], cov[:, 2, 2]
    a01, a02, a12 = cov[:, 0, 1], cov[:, 0, 2], cov[:, 1, 2]
    total = a00 + a11 + a22
    mean = total / 3.0
    b00, b11, b22 = a00 - mean, a11 - mean, a22 - mean
    off = a01 * a01 + a02 * a02 + a12 * a12
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * off) / 6.0)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    safe_p = np.where(p > 0, p, 1.0)
    half_det = np.clip(det / (2.0 * safe_p**3), -1.0, 1.0)
    smallest = mean + 2.0 * p * np.cos(np.arccos(half_det) / 3.0 + 2.0 * np.pi / 3.0)
    smallest = np.clip(smallest, 0.0, None)
    # rows of C - l0 I, each orthogonal to the eigenvector; their cross products are parallel to it
    d0, d1, d2 = a00 - smallest, a11 - smallest, a22 - smallest
    rows = ((d0, a01, a02), (a01, d1, a12), (a02, a12, d2))
    best = best_norm = None
    for i, j in ((0, 1), (0, 2), (1, 2)):
        (x0, y0, z0), (x1, y1, z1) = rows[i], rows[j]
        cross = (y0 * z1 - z0 * y1, z0 * x1 - x0 * z1, x0 * y1 - y0 * x1)
        norm = cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]
        if best is None:
            best, best_norm = cross, norm
        else:
            larger = norm > best_norm
            best = tuple(np.where(larger, c, b) for c, b in zip(cross, best))
            best_norm = np.where(larger, norm, best_norm)
    length = np.sqrt(best_norm)
    normal_z = np.abs(best[2]) / np.where(length > 0, length, 1.0)
    # l0 = l1: the rows span only the line direction (or nothing); take a normal to the longest row
    degenerate = length <= 1e-12 * total * total
    if np.any(degenerate):
        stacked = np.stack([np.stack(row, axis=1) for row in rows], axis=1)[degenerate]  # (D, 3 rows, 3)
        row_norms = np.sum(stacked * stacked, axis=2)
        direction = stacked[np.arange(stacked.shape[0]), np.argmax(row_norms, axis=1)]
        fallback = np.cross(direction, np.eye(3)[np.argmin(np.abs(direction), axis=1)])
        fallback_length = np.sqrt(np.sum(fallback * fallback, axis=1))
        normal_z[degenerate] = np.where(
            fallback_length > 0, np.abs(fallback[:, 2]) / np.where(fallback_length > 0, fallback_length, 1.0), 1.0
        )
    return smallest, total, normal_z


# -------------------------------------------------------------------------------------------- extractor


def features_from_cloud(cloud: np.ndarray, names: Iterable[str]) -> np.ndarray:
    """(N, F) float32 matrix of the feature fields ``names`` of a cloud (flattened); PointCloudFormatError."""
    names = list(names)
    present = cloud.dtype.names or ()
    missing = [n for n in names if n not in present]
    if missing:
        raise PointCloudFormatError(f"cloud lacks feature field(s) {missing}")
    flat = cloud.reshape(-1)
    out = np.empty((flat.shape[0], len(names)), np.float32)
    for i, name in enumerate(names):
        out[:, i] = flat[name]
    return out


class FeatureExtractor:
    """Computes the configured feature groups for a coloured, levelled cloud and its RGB image.

    ``colour_reference`` is the (3, 256) histogram the images are normalised against (from
    :meth:`compute_colour_reference` on the training images with the config's ``normalisation``, stored in the
    model file).  Without a reference, or with ``normalisation`` ``none``, images are used as they are.  Not thread-safe (it keeps the texture
    work arrays from one image to the next): one extractor per thread.
    """

    def __init__(self, config: FeatureConfig | None = None, colour_reference: np.ndarray | None = None) -> None:
        self.config = config if config is not None else FeatureConfig()
        self.colour_reference = None if colour_reference is None else _check_reference(colour_reference)
        self._groups = self.config.resolved_groups
        self._names = tuple(self._group_names())
        self._workspace = Workspace()  # the texture maps' memory, kept from frame to frame

    @staticmethod
    def compute_colour_reference(images: Iterable[np.ndarray], normalisation: str = "histogram") -> np.ndarray:
        """The (3, 256) reference histogram of ``normalisation`` over the training images (whole images for
        ``histogram``, their soil pixels for the soil methods: :func:`~weedseg_ros.core.illumination.
        reference_histogram`)."""
        return reference_histogram(images, normalisation)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the feature fields, in the column order of :meth:`feature_matrix`."""
        return self._names

    @property
    def groups(self) -> tuple[str, ...]:
        return self._groups

    @property
    def matching_active(self) -> bool:
        return self.config.normalisation != "none" and self.colour_reference is not None

    @property
    def uses_image_groups(self) -> bool:
        """Whether a group sampled at the image's pixels (texture, blob) is extracted."""
        return any(g in IMAGE_GROUPS for g in self._groups)

    @property
    def needs_image(self) -> bool:
        """Whether :meth:`feature_matrix` needs the RGB image: a texture or blob group, or the colour group with
        the image normalised to the colour reference (:attr:`matching_active`)."""
        return self.uses_image_groups or ("colour" in self._groups and self.matching_active)

    def _group_names(self) -> list[str]:
        cfg = self.config
        per_group = {
            "range": RANGE_NAMES,
            "canopy": CANOPY_NAMES,
            "colour": COLOUR_NAMES,
            "gray": GRAY_NAMES,
            "hog": tuple(str(b) for b in range(cfg.hog_bins)),
            "fourier": tuple(str(b) for b in range(cfg.fourier_bins)),
            "laws": tuple(canonical_laws(m).lower() for m in cfg.laws_masks),
            "lbp": tuple(str(c) for c in range(cfg.lbp_points + 2)),
            "blob": BLOB_NAMES,
        }
        return [f"f_{group}_{name}" for group in self._groups for name in per_group[group]]

    def extract(self, cloud: np.ndarray, rgb_image: np.ndarray | None = None, *,
                rows: np.ndarray | None = None) -> np.ndarray:
        """``cloud`` (all fields kept) plus one FLOAT32 field per feature (existing ones overwritten).

        ``rows`` (an index array or a boolean mask over the flattened cloud): only those rows are returned,
        flat, with their features (:meth:`feature_matrix` ``rows``); range neighbourhoods still use the whole
        cloud.
        """
        matrix = self.feature_matrix(cloud, rgb_image, rows=rows)
        if rows is None:
            return with_fields(cloud, {name: matrix[:, i].reshape(cloud.shape) for i, name in enumerate(self._names)})
        selected = cloud.reshape(-1)[_query_rows(rows, cloud.size)]
        return with_fields(selected, {name: matrix[:, i] for i, name in enumerate(self._names)})

    def feature_matrix(
        self, cloud: np.ndarray, rgb_image: np.ndarray | None = None, rows: np.ndarray | None = None
    ) -> np.ndarray:
        """The features of the (flattened) cloud as an (N, F) float32 matrix in :attr:`feature_names` order.

        ``rows`` (an index array or a boolean mask over the flattened cloud) computes the features of those
        points only, as an (len(rows), F) matrix equal to the same rows of the full matrix: the range
        neighbourhoods are still taken among all finite points of the cloud, colour and texture are per point
        (texture windows are reduced at the rows' pixels only).
        """
        if not isinstance(cloud, np.ndarray) or cloud.dtype.names is None:
            raise PointCloudFormatError("cloud must be a numpy structured array")
        whole = cloud.reshape(-1)
        selected = None if rows is None else _query_rows(rows, whole.shape[0])
        flat = whole if selected is None else whole[selected]
        image = None if rgb_image is None else _check_rgb_image(rgb_image)
        uses_image_groups = self.uses_image_groups
        if image is None and self.needs_image:
            raise ImageFormatError("texture and blob features and histogram-matched colour need the RGB image")
        if image is not None and self.matching_active:
            lut = normalisation_lut(image, self.colour_reference, self.config.normalisation)
            image = apply_lut(image, lut)
        else:
            lut = None
        columns: list[np.ndarray] = []
        needs_pixels = uses_image_groups or ("colour" in self._groups and "rgb" not in (flat.dtype.names or ()))
        pixel = self._pixels(flat, image) if image is not None and needs_pixels else None
        if "range" in self._groups:
            columns.append(self._range(whole, selected))
        if "canopy" in self._groups:
            columns.append(self._canopy(whole, selected))
        if "colour" in self._groups:
            columns.append(self._colour(flat, image, lut, pixel))
        if uses_image_groups:
            columns.append(self._texture(image, pixel, flat.shape[0]))
        if not columns:
            return np.empty((flat.shape[0], 0), np.float32)
        return np.ascontiguousarray(np.hstack(columns), dtype=np.float32)

    # --- per group -------------------------------------------------------------------------------------

    def _range(self, flat: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Range features of ``rows`` of ``flat`` (default: all), neighbourhoods among all its finite points."""
        names = flat.dtype.names
        if "intensity" not in names:
            raise PointCloudFormatError("range features need an 'intensity' field")
        points = xyz(flat)
        finite = np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])
        rows = np.arange(flat.shape[0]) if rows is None else rows
        out = np.full((rows.size, len(RANGE_NAMES)), np.nan, np.float32)
        finite_rows = finite[rows]
        out[:, 0] = np.where(finite_rows, flat["z"][rows], np.nan)
        position = np.cumsum(finite) - 1  # row -> its index among the finite points
        out[finite_rows, 1:4] = range_shape_features(
            points[finite], self.config.k_neighbours, self.config.radius, position[rows[finite_rows]]
        )
        out[:, 4] = flat["intensity"][rows]
        return out

    def _canopy(self, flat: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Canopy features of ``rows`` of ``flat`` (default: all), the top view built from all its finite points."""
        points = xyz(flat)
        finite = np.isfinite(points).all(axis=1)
        rows = np.arange(flat.shape[0]) if rows is None else rows
        out = np.full((rows.size, len(CANOPY_NAMES)), np.nan, np.float32)
        finite_rows = finite[rows]
        position = np.cumsum(finite) - 1  # row -> its index among the finite points
        cfg = self.config
        out[finite_rows] = canopy_features(
            points[finite], position[rows[finite_rows]], cell=cfg.canopy_cell, radius=cfg.canopy_radius,
            ground_radius=cfg.canopy_ground_radius, min_height=cfg.canopy_min_height)
        return out

    @staticmethod
    def _pixels(flat: np.ndarray, image: np.ndarray) -> np.ndarray:
        """Linear pixel index per point (row * W + col), -1 where the point has no pixel."""
        names = flat.dtype.names
        if "u" not in names or "v" not in names:
            raise PointCloudFormatError("colour/texture features need the pixel fields 'u' and 'v'")
        height, width = image.shape[:2]
        u = np.asarray(flat["u"], np.float64)
        v = np.asarray(flat["v"], np.float64)
        ok = np.isfinite(u) & np.isfinite(v)
        col = np.floor(np.where(ok, u, -1.0) + 0.5)
        row = np.floor(np.where(ok, v, -1.0) + 0.5)
        ok &= (col >= 0) & (col < width) & (row >= 0) & (row < height)
        if "visible" in names:
            ok &= flat["visible"] != 0
        return np.where(ok, row * width + col, -1).astype(np.int64)

    def _colour(
        self, flat: np.ndarray, image: np.ndarray | None, lut: np.ndarray | None, pixel: np.ndarray | None
    ) -> np.ndarray:
        names = flat.dtype.names
        n = flat.shape[0]
        if "rgb" in names:
            values = np.asarray(flat["rgb"])
            has = ~np.isnan(values) if values.dtype.kind == "f" else np.ones(n, bool)
            if "visible" in names:
                has &= flat["visible"] != 0
            rgb = unpack_rgb(values)
            if lut is not None:
                rgb = apply_lut(rgb, lut)
        elif image is not None and pixel is not None:
            has = pixel >= 0
            rgb = image.reshape(-1, 3)[np.where(has, pixel, 0)]  # image is matched already
        else:
            raise PointCloudFormatError("colour features need an 'rgb' field or the image with 'u', 'v'")
        out = np.full((n, len(COLOUR_NAMES)), np.nan, np.float32)
        out[has] = colour_features(rgb[has], self.config.vari_min_denominator, self.config.vari_limit)
        return out

    def _texture(self, image: np.ndarray, pixel: np.ndarray, n: int) -> np.ndarray:
        cfg = self.config
        height, width = image.shape[:2]
        work = self._workspace.start((height, width))
        gray = work.array("gray", (height, width), np.float32)
        gray[...] = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY, dst=work.array("gray8", (height, width), np.uint8))
        gray /= 255.0
        has = pixel >= 0
        unique_pixels, inverse = np.unique(pixel[has], return_inverse=True)
        rows, cols = unique_pixels // width, unique_pixels % width
        blocks = []
        for group in self._groups:
            if group == "gray":
                blocks.append(gray_features(gray, cfg.gray_window, rows, cols, work))
            elif group == "hog":
                blocks.append(hog_features(gray, cfg.hog_window, cfg.hog_bins, rows, cols, work))
            elif group == "fourier":
                blocks.append(fourier_features(gray, cfg.fourier_window, cfg.fourier_bins, rows, cols, work))
            elif group == "laws":
                blocks.append(laws_features(gray, cfg.laws_window, cfg.laws_masks, rows, cols, work))
            elif group == "lbp":
                blocks.append(lbp_features(gray, cfg.lbp_window, cfg.lbp_radius, cfg.lbp_points, rows, cols, work))
            elif group == "blob":
                blocks.append(blob_features(image, rows, cols, cfg.blob_window))
        per_pixel = np.hstack(blocks)
        out = np.full((n, per_pixel.shape[1]), np.nan, np.float32)
        out[has] = per_pixel[inverse.reshape(-1)]
        return out
