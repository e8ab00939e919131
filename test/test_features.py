"""Feature extraction: geometry by derivation, colour indices by hand, histogram matching, texture separation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from weedseg_ros.core import texture
from weedseg_ros.core.colour import pack_rgb_float
from weedseg_ros.core.config import replace
from weedseg_ros.core.features import (
    FeatureConfig,
    FeatureExtractor,
    colour_features,
    colour_histogram,
    feature_config_from_dict,
    feature_config_to_dict,
    feature_group,
    features_from_cloud,
    histogram_matching_lut,
    range_shape_features,
)
from weedseg_ros.core.neighbours import knn
from weedseg_ros.core.texture import _BORDER, _HOG_EPS, _LAWS_MASK, _LAWS_VECTORS, _LBP_TOLERANCE, _fourier_ring_weights
from weedseg_ros.errors import ConfigError, ImageFormatError, PointCloudFormatError

DTYPE = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("rgb", "f4"), ("u", "f4"),
                  ("v", "f4"), ("ring", "u2")])


def _cloud(points: np.ndarray, rgb: np.ndarray | None = None, uv: np.ndarray | None = None) -> np.ndarray:
    n = points.shape[0]
    cloud = np.zeros(n, DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = points.T
    cloud["intensity"] = np.arange(n) % 100
    cloud["ring"] = np.arange(n) % 16
    cloud["rgb"] = pack_rgb_float(rgb if rgb is not None else np.full((n, 3), 128))
    if uv is not None:
        cloud["u"], cloud["v"] = uv.T
    else:
        cloud["u"] = cloud["v"] = np.nan
    return cloud


def _range_only(**changes) -> FeatureExtractor:
    return FeatureExtractor(FeatureConfig(groups=("range",), **changes))


def _range(cloud: np.ndarray, **changes) -> dict[str, np.ndarray]:
    extractor = _range_only(**changes)
    matrix = extractor.feature_matrix(cloud)
    return {name[len("f_range_"):]: matrix[:, i] for i, name in enumerate(extractor.feature_names)}


# ----------------------------------------------------------------------------------------------- range


def test_plane_has_zero_curvature_and_the_plane_normal():
    rng = np.random.default_rng(0)
    tilt = np.deg2rad(25.0)
    xy = rng.uniform(-1, 1, (3000, 2))
    points = np.column_stack([xy[:, 0], xy[:, 1], np.tan(tilt) * xy[:, 0]])
    features = _range(_cloud(points), k_neighbours=20)
    assert np.nanmax(features["curvature"]) < 1e-6
    np.testing.assert_allclose(features["normal_z"], np.cos(tilt), atol=1e-4)
    np.testing.assert_allclose(features["height"], points[:, 2], atol=1e-6)


def test_sphere_curvature_matches_the_cap_derivation():
    """Points uniform on a sphere of radius R; neighbours within chord r form a cap of half-angle alpha with
    c = cos(alpha) = 1 - r^2 / (2 R^2).  On a cap, cos(theta) is uniform on [c, 1], so the covariance has
    normal variance R^2 (1-c)^2 / 12 and tangential variances R^2 (1-c)(2+c) / 6 (each of two axes), hence
    sigma = l0 / (l0 + l1 + l2) = (1 - c) / (9 + 3c)  (~ alpha^2 / 24 for small caps)."""
    rng = np.random.default_rng(1)
    R, r = 1.0, 0.3
    direction = rng.normal(size=(8000, 3))  # ~180 points per cap: all of them within k
    points = R * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    c = 1.0 - r**2 / (2.0 * R**2)
    expected = (1.0 - c) / (9.0 + 3.0 * c)
    features = _range(_cloud(points), k_neighbours=400, radius=r)
    assert np.median(features["curvature"]) == pytest.approx(expected, rel=0.05)
    # the normal of a sphere is radial
    np.testing.assert_allclose(np.median(np.abs(features["normal_z"] - np.abs(points[:, 2]))), 0.0, atol=0.01)


def test_z_std_equals_brute_force_knn_std():
    rng = np.random.default_rng(2)
    points = rng.uniform(0, 1, (500, 3)) * [1.0, 1.0, 0.1]
    features = _range(_cloud(points), k_neighbours=10)
    distances = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    nearest = np.argsort(distances, axis=1)[:, :10]
    np.testing.assert_allclose(features["z_std"], points[nearest, 2].std(axis=1), rtol=1e-4, atol=1e-6)


def test_range_missing_values_are_nan():
    rng = np.random.default_rng(3)
    points = rng.uniform(0, 1, (200, 3)) * [1, 1, 0.01]
    points[5] = np.nan
    points[6] = [50.0, 50.0, 0.0]  # isolated: no neighbour within the radius
    features = _range(_cloud(points), k_neighbours=8, radius=0.3)
    for name in ("height", "z_std", "normal_z", "curvature"):
        assert np.isnan(features[name][5])
    assert np.isnan(features["curvature"][6]) and features["height"][6] == 0.0
    assert features["intensity"][5] == 5.0  # intensity is a measurement, kept for every point
    assert np.all(np.isfinite(features["curvature"][:5]))


def _reference_shape_features(points: np.ndarray, k: int, radius: float) -> np.ndarray:
    """The previous implementation: cKDTree k-NN, centred covariance, np.linalg.eigh (and its eigenvalues)."""
    n = points.shape[0]
    out = np.full((n, 3), np.nan)
    eigenvalues = np.zeros((n, 3))
    if n < 3:
        return out, eigenvalues
    k = min(k, n)
    _, index = cKDTree(points).query(points, k=k, distance_upper_bound=radius if radius > 0 else np.inf)
    index = index.reshape(n, k)
    valid = index < n
    count = valid.sum(axis=1)
    weight = valid.astype(np.float64)[:, :, None]
    neighbours = np.vstack([points, np.zeros((1, 3))])[index]
    mean = np.sum(neighbours * weight, axis=1) / np.maximum(count, 1)[:, None]
    centred = (neighbours - mean[:, None, :]) * weight
    cov = (centred.transpose(0, 2, 1) @ centred) / np.maximum(count, 1)[:, None, None]
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    eigenvalues = np.maximum(eigenvalues, 0.0)
    total = eigenvalues.sum(axis=1)
    enough = (count >= 3) & (total > 0)
    out = np.column_stack(
        [np.sqrt(cov[:, 2, 2]), np.abs(eigenvectors[:, 2, 0]), eigenvalues[:, 0] / np.where(total > 0, total, 1.0)]
    )
    out[~enough] = np.nan
    return out, eigenvalues


def _field_cloud(rng: np.random.Generator, n_ground: int = 8000, n_plants: int = 2000) -> np.ndarray:
    """A field strip: noisy ground plane plus plant blobs (the kind of cloud the integrator hands on)."""
    ground = np.column_stack([rng.uniform(0, 3, n_ground), rng.uniform(-0.7, 0.7, n_ground),
                              rng.normal(0, 0.004, n_ground)])
    centres = rng.uniform([0, -0.7], [3, 0.7], (25, 2))
    xy = centres[rng.integers(0, 25, n_plants)] + rng.normal(0, 0.03, (n_plants, 2))
    plants = np.column_stack([xy, np.abs(rng.normal(0.04, 0.03, n_plants))])
    return rng.permutation(np.vstack([ground, plants])) + [12.0, -4.0, 0.0]  # odom: away from the origin


def _assert_same_shape_features(fast: np.ndarray, reference: np.ndarray, eigenvalues: np.ndarray) -> None:
    """z std and curvature to rel 1e-4 / abs 1e-6, |n_z| to 1e-4 where the normal is defined: where the two
    smallest eigenvalues (nearly) coincide the normal is any vector of a plane, and a few such rows are skipped."""
    np.testing.assert_array_equal(np.isnan(fast), np.isnan(reference))
    ok = ~np.isnan(reference[:, 0])
    for column in (0, 2):
        np.testing.assert_allclose(fast[ok, column], reference[ok, column], rtol=1e-4, atol=1e-6)
    gap = eigenvalues[:, 1] - eigenvalues[:, 0]
    defined = ok & (gap > 1e-3 * eigenvalues.sum(axis=1))
    assert defined.sum() >= 0.95 * ok.sum()
    np.testing.assert_allclose(fast[defined, 1], reference[defined, 1], atol=1e-4)


@pytest.mark.parametrize("radius", [0.0, 0.02])
def test_shape_features_equal_the_reference_implementation(radius):
    points = _field_cloud(np.random.default_rng(20))
    reference, eigenvalues = _reference_shape_features(points, 16, radius)
    fast = range_shape_features(points, 16, radius)
    assert fast.shape == (points.shape[0], 3) and fast.dtype == np.float32
    _assert_same_shape_features(fast, reference, eigenvalues)
    if radius > 0:
        assert np.isnan(reference[:, 0]).sum() > 0  # the radius leaves some points with < 3 neighbours


def test_knn_ranks_near_ties_in_float64():
    """Neighbours 1e-7 m apart in distance, 1000 m from the cloud's centre (float32 resolves 6e-5 m there):
    the k nearest are still exactly those of a float64 search."""
    rng = np.random.default_rng(25)
    direction = rng.normal(size=(40, 3))
    ring = 0.1 + 1e-7 * rng.permutation(40)[:, None]
    centre = np.array([1000.0, 0.0, 0.0])
    points = np.vstack([centre, centre + ring * direction / np.linalg.norm(direction, axis=1, keepdims=True),
                        rng.normal(0, 0.1, (20, 3)) - centre])
    for k in (5, 11, 20, 33):
        found = knn(points, k, query=np.array([0]))
        _, expected = cKDTree(points).query(points[:1], k=k)
        assert set(found[0]) == set(expected[0])
    radius = knn(points, 50, radius=0.1 + 20.5e-7, query=np.array([0]))
    assert np.sum(radius < points.shape[0]) == 1 + 21


def test_shape_features_of_float32_points_equal_those_of_the_same_values_in_float64():
    points = _field_cloud(np.random.default_rng(21), 3000, 600).astype(np.float32)
    np.testing.assert_array_equal(range_shape_features(points, 12, 0.0),
                                  range_shape_features(points.astype(np.float64), 12, 0.0))


def test_shape_features_of_a_query_subset_equal_the_full_rows():
    rng = np.random.default_rng(22)
    points = _field_cloud(rng, 5000, 1000)
    full = range_shape_features(points, 16, 0.0)
    rows = rng.choice(points.shape[0], 600, replace=False)
    np.testing.assert_array_equal(range_shape_features(points, 16, 0.0, query=rows), full[rows])
    mask = np.zeros(points.shape[0], bool)
    mask[rows] = True
    np.testing.assert_array_equal(range_shape_features(points, 16, 0.0, query=mask), full[mask])
    assert range_shape_features(points, 16, 0.0, query=np.array([], np.int64)).shape == (0, 3)
    with pytest.raises(PointCloudFormatError):
        range_shape_features(points, 16, 0.0, query=mask[:-1])
    with pytest.raises(PointCloudFormatError):
        range_shape_features(points, 16, 0.0, query=np.array([points.shape[0]]))


def test_shape_features_degenerate_neighbourhoods():
    rng = np.random.default_rng(23)
    # every point twice: the k-th neighbour ties with its duplicate, whose coordinates are the same
    base = _field_cloud(rng, 1500, 300)
    doubled = np.vstack([base, base])
    reference, eigenvalues = _reference_shape_features(doubled, 16, 0.0)
    _assert_same_shape_features(range_shape_features(doubled, 16, 0.0), reference, eigenvalues)
    # fewer than 3 points, or k larger than the cloud
    assert np.all(np.isnan(range_shape_features(base[:2], 16, 0.0)))
    few = range_shape_features(base[:5], 16, 0.0)
    reference, eigenvalues = _reference_shape_features(base[:5], 16, 0.0)
    _assert_same_shape_features(few, reference, eigenvalues)
    # all neighbours at one place: no covariance, NaN
    assert np.all(np.isnan(range_shape_features(np.ones((10, 3)), 4, 0.0)))
    # points on a line: zero curvature and z std of a horizontal line, the normal is some unit normal
    line = np.column_stack([np.linspace(0, 1, 50), np.linspace(0, 2, 50), np.zeros(50)])
    features = range_shape_features(line, 6, 0.0)
    np.testing.assert_allclose(features[:, [0, 2]], 0.0, atol=1e-7)
    assert np.all((features[:, 1] >= 0) & (features[:, 1] <= 1))
    # the radius cuts neighbourhoods: an isolated pair has NaN, a cluster of 4 has its 4 points only
    cluster = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01], [5, 5, 5], [5.01, 5, 5]], float)
    features = range_shape_features(cluster, 16, 0.1)
    assert np.all(np.isnan(features[4:])) and np.all(np.isfinite(features[:4]))
    np.testing.assert_allclose(features[:4, 0], np.std(cluster[:4, 2]), rtol=1e-6)


def test_feature_matrix_of_rows_equals_the_rows_of_the_full_matrix():
    rng = np.random.default_rng(24)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    points = _field_cloud(rng, 1500, 300)
    n = points.shape[0]
    uv = np.column_stack([rng.uniform(-5, 68, n), rng.uniform(-5, 52, n)])  # some outside the image
    cloud = _cloud(points, rgb=rng.integers(0, 256, (n, 3)), uv=uv)
    cloud["x"][:10] = np.nan  # non-finite points: dropped from every neighbourhood, NaN range features
    extractor = FeatureExtractor(FeatureConfig(), colour_reference=colour_histogram([image]))
    full = extractor.feature_matrix(cloud, image)
    rows = np.concatenate([np.arange(5), rng.choice(np.arange(10, n), 200, replace=False)])
    np.testing.assert_array_equal(extractor.feature_matrix(cloud, image, rows=rows), full[rows])
    mask = np.zeros(n, bool)
    mask[rows] = True
    np.testing.assert_array_equal(extractor.feature_matrix(cloud, image, rows=mask), full[mask])
    assert np.all(np.isnan(full[:10, 1:4])) and np.all(np.isfinite(full[10:, 1:4]))
    with pytest.raises(PointCloudFormatError):
        extractor.feature_matrix(cloud, image, rows=np.array([0.5]))


# ----------------------------------------------------------------------------------------------- colour


def test_colour_indices_by_hand_including_the_vari_guard():
    rgb = np.array([[51, 153, 102], [0, 0, 0], [102, 51, 153], [255, 255, 0], [51, 51, 204]], np.uint8)
    out = colour_features(rgb, vari_min_denominator=0.02, vari_limit=5.0)
    # pixel 0: R,G,B = 0.2, 0.6, 0.4
    np.testing.assert_allclose(out[0, :3], [0.2 / 1.2, 0.6 / 1.2, 0.4 / 1.2], rtol=1e-6)
    np.testing.assert_allclose(out[0, 3], 2 * 0.5 - 1 / 6 - 1 / 3, atol=1e-6)  # ExG
    np.testing.assert_allclose(out[0, 4], 0.6 - 0.39 * 0.2 - 0.61 * 0.4, atol=1e-6)  # TGI
    np.testing.assert_allclose(out[0, 5], (0.6 - 0.2) / (0.6 + 0.2 - 0.4), atol=1e-6)  # VARI = 1
    # black: chromaticities 1/3, indices 0, VARI denominator 0 -> 0
    np.testing.assert_allclose(out[1], [1 / 3, 1 / 3, 1 / 3, 0, 0, 0], atol=1e-6)
    # pixel 2: R,G,B = 0.4, 0.2, 0.6 -> G + R - B = 0 exactly -> guard gives 0
    assert out[2, 5] == 0.0
    # pixel 3: G + R - B = 2 -> VARI = 0
    assert out[3, 5] == pytest.approx(0.0)
    # pixel 4: R,G,B = 0.2, 0.2, 0.8 -> denominator -0.4, numerator 0 -> 0; a tiny denominator is clipped:
    tiny = colour_features(np.array([[100, 110, 205]], np.uint8), 0.02, 5.0)  # den = 5/255 ~ 0.0196 < 0.02
    assert tiny[0, 5] == 0.0
    clipped = colour_features(np.array([[100, 110, 200]], np.uint8), 0.02, 5.0)  # den 10/255, num 10/255 -> 1
    assert clipped[0, 5] == pytest.approx(1.0)
    big = colour_features(np.array([[10, 200, 204]], np.uint8), 0.02, 5.0)  # den 6/255, num 190/255 -> 31.7
    assert big[0, 5] == pytest.approx(5.0)


def test_histogram_matching_maps_onto_the_reference():
    rng = np.random.default_rng(4)
    reference_image = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)  # ~uniform histogram
    dark = (rng.beta(2, 6, (120, 160, 3)) * 255).astype(np.uint8)  # skewed dark histogram
    reference = colour_histogram([reference_image])
    assert reference.shape == (3, 256) and np.allclose(reference.sum(axis=1), 1.0)
    lut = histogram_matching_lut(dark, reference)
    assert np.all(np.diff(lut.astype(int), axis=1) >= 0)  # monotonic
    matched = np.stack([lut[c][dark[..., c]] for c in range(3)], axis=2)
    matched_cdf = np.cumsum(colour_histogram([matched]), axis=1)
    reference_cdf = np.cumsum(reference, axis=1)
    dark_cdf = np.cumsum(colour_histogram([dark]), axis=1)
    assert np.max(np.abs(matched_cdf - reference_cdf)) < 0.03
    assert np.max(np.abs(dark_cdf - reference_cdf)) > 0.4
    # matching an image to its own histogram changes nothing
    own = histogram_matching_lut(dark, colour_histogram([dark]))
    values = np.unique(dark[..., 0])
    np.testing.assert_array_equal(own[0][values], values)


def test_colour_features_use_the_matched_colours_and_the_image_when_rgb_is_absent():
    rng = np.random.default_rng(5)
    image = (rng.beta(2, 5, (60, 80, 3)) * 255).astype(np.uint8)
    reference = colour_histogram([rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)])
    uv = np.column_stack([rng.uniform(0, 79, 300), rng.uniform(0, 59, 300)])
    pixel_rgb = image[np.floor(uv[:, 1] + 0.5).astype(int), np.floor(uv[:, 0] + 0.5).astype(int)]
    cloud = _cloud(rng.uniform(0, 1, (300, 3)), rgb=pixel_rgb, uv=uv)
    extractor = FeatureExtractor(FeatureConfig(groups=("colour",), normalisation="histogram"),
                                 colour_reference=reference)
    from_field = extractor.feature_matrix(cloud, image)
    lut = histogram_matching_lut(image, reference)
    matched = np.stack([lut[c][pixel_rgb[:, c]] for c in range(3)], axis=1)
    np.testing.assert_allclose(from_field, colour_features(matched, 0.02, 5.0), atol=1e-6)
    no_rgb = cloud[["x", "y", "z", "intensity", "u", "v"]]
    np.testing.assert_allclose(extractor.feature_matrix(no_rgb, image), from_field, atol=1e-6)
    unmatched = FeatureExtractor(FeatureConfig(groups=("colour",), normalisation="none"), reference)
    np.testing.assert_allclose(unmatched.feature_matrix(cloud), colour_features(pixel_rgb, 0.02, 5.0), atol=1e-6)


# ---------------------------------------------------------------------------------------------- texture


# The previous whole-image implementations of the texture groups (the references the per-sample ones equal):
# every per-pixel map filtered over the whole image, then sampled at the pixels.


_REFERENCE_FFT_CHUNK = 4096


def _reference_box(image: np.ndarray, window: int) -> np.ndarray:
    return cv2.boxFilter(image, cv2.CV_32F, (window, window), normalize=True, borderType=_BORDER)


def _reference_gray(gray: np.ndarray, window: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    mean = _reference_box(gray, window)
    mean_sq = _reference_box(gray * gray, window)
    var = np.maximum(mean_sq - mean * mean, 0.0)
    return np.column_stack([mean[rows, cols], var[rows, cols]])


def _reference_hog(gray: np.ndarray, window: int, bins: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Orientation histogram: gradient magnitude split linearly between the two nearest of ``bins`` over [0, pi)."""
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=1, borderType=_BORDER)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=1, borderType=_BORDER)
    magnitude = np.sqrt(gx * gx + gy * gy)
    position = (np.mod(np.arctan2(gy, gx), np.pi) / (np.pi / bins) - 0.5).astype(np.float32)
    lower = np.floor(position)
    frac = position - lower
    lower = np.mod(lower.astype(np.int32), bins)
    upper = np.mod(lower + 1, bins)
    hist = np.empty((rows.size, bins), np.float32)
    for b in range(bins):  # a loop over orientation maps, each filtered over the whole image
        energy = magnitude * ((lower == b) * (1.0 - frac) + (upper == b) * frac)
        hist[:, b] = _reference_box(energy.astype(np.float32), window)[rows, cols]
    norm = np.sqrt(np.sum(hist * hist, axis=1, keepdims=True) + _HOG_EPS**2)
    return hist / norm


def _reference_fourier(gray: np.ndarray, window: int, bins: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Share of the patch's spectral energy in each radial frequency ring (all 0 for a flat patch)."""
    before = window // 2
    padded = cv2.copyMakeBorder(gray, before, window - 1 - before, before, window - 1 - before, _BORDER)
    patches_view = np.lib.stride_tricks.sliding_window_view(padded, (window, window))
    hann = np.outer(np.hanning(window), np.hanning(window)).astype(np.float32)
    ring, weights = _fourier_ring_weights(window, bins)
    one_hot = np.zeros((ring.size, bins), np.float64)
    inside = ring.reshape(-1) >= 0
    one_hot[np.flatnonzero(inside), ring.reshape(-1)[inside]] = weights.reshape(-1)[inside]
    out = np.empty((rows.size, bins), np.float32)
    for start in range(0, rows.size, _REFERENCE_FFT_CHUNK):
        stop = min(rows.size, start + _REFERENCE_FFT_CHUNK)
        patches = patches_view[rows[start:stop], cols[start:stop]].astype(np.float32)
        patches -= patches.mean(axis=(1, 2), keepdims=True)
        spectrum = np.fft.rfft2(patches * hann)
        power = (spectrum.real**2 + spectrum.imag**2).reshape(stop - start, -1)
        energy = power @ one_hot
        total = energy.sum(axis=1, keepdims=True)
        out[start:stop] = np.where(total > 1e-12, energy / np.where(total > 1e-12, total, 1.0), 0.0)
    return out


def _reference_laws(
    gray: np.ndarray, window: int, masks: tuple[str, ...], rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """Laws' texture energy: mean-removed image, 5x5 separable masks, windowed mean of |response|."""
    detail = gray - _reference_box(gray, window)
    out = np.empty((rows.size, len(masks)), np.float32)
    for m, mask in enumerate(masks):
        a, b = _LAWS_MASK.match(mask.upper()).groups()
        pairs = {(a, b), (b, a)}
        energy = np.zeros(rows.size, np.float32)
        for horizontal, vertical in pairs:
            response = cv2.sepFilter2D(
                detail, cv2.CV_32F, _LAWS_VECTORS[horizontal], _LAWS_VECTORS[vertical], borderType=_BORDER
            )
            energy += _reference_box(np.abs(response), window)[rows, cols]
        out[:, m] = energy / len(pairs)
    return out


def _reference_lbp(
    gray: np.ndarray, window: int, radius: float, points: int, rows: np.ndarray, cols: np.ndarray
) -> np.ndarray:
    """Histogram of rotation-invariant uniform LBP codes (0..P = number of set bits, P+1 = non-uniform)."""
    height, width = gray.shape
    grid_x, grid_y = np.meshgrid(np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32))
    angles = 2.0 * np.pi * np.arange(points) / points
    bits = np.empty((points, height, width), bool)
    for p, angle in enumerate(angles):  # a loop over the P circle samples, each a whole-image remap
        neighbour = cv2.remap(
            gray,
            grid_x + np.float32(radius * np.cos(angle)),
            grid_y - np.float32(radius * np.sin(angle)),
            cv2.INTER_LINEAR,
            borderMode=_BORDER,
        )
        bits[p] = neighbour >= gray - _LBP_TOLERANCE
    ones = bits.sum(axis=0)
    transitions = np.sum(bits != np.roll(bits, 1, axis=0), axis=0)
    codes = np.where(transitions <= 2, ones, points + 1)
    out = np.empty((rows.size, points + 2), np.float32)
    for code in range(points + 2):
        out[:, code] = _reference_box((codes == code).astype(np.float32), window)[rows, cols]
    return out


def _texture_gray(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A gray image as the extractor makes it: noise, a smooth blob field, a flat block and two ramps."""
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    image[: height // 2] = cv2.GaussianBlur(image[: height // 2], (0, 0), 2.0)
    image[height // 3 : height // 3 + 12, : width // 3] = 90  # flat: zero spectrum, LBP ties
    image[-6:, :, :] = np.linspace(0, 255, width).astype(np.uint8)[:, None]
    image[-12:-6, :, :] = np.linspace(255, 0, width).astype(np.uint8)[:, None]  # gradient angle pi
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def _sample_pixels(rng: np.random.Generator, shape: tuple[int, int], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel of the image border (corners included) plus ``n`` distinct random pixels."""
    height, width = shape
    border = np.zeros(shape, bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    border[[1, -2], :] = border[:, [1, -2]] = True
    chosen = np.zeros(height * width, bool)
    chosen[rng.choice(height * width, n, replace=False)] = True
    pixel = np.flatnonzero(chosen | border.reshape(-1))
    return pixel // width, pixel % width


TEXTURE_CASES = [  # (group, parameters after the gray image, as texture.<group>_features takes them)
    ("gray", (3,)), ("gray", (15,)), ("gray", (31,)),
    ("hog", (3, 8)), ("hog", (15, 8)), ("hog", (9, 2)), ("hog", (21, 13)), ("hog", (5, 36)),
    ("fourier", (16, 6)), ("fourier", (4, 1)), ("fourier", (7, 3)), ("fourier", (23, 9)), ("fourier", (32, 32)),
    ("laws", (15, FeatureConfig().laws_masks)), ("laws", (5, ("L5L5", "W5W5", "E5W5", "W5R5"))),
    ("laws", (21, ("S5W5", "L5E5"))),
    ("lbp", (15, 1.0, 8)), ("lbp", (3, 1.0, 4)), ("lbp", (9, 1.5, 12)), ("lbp", (15, 2.5, 16)), ("lbp", (7, 3.0, 24)),
]


@pytest.mark.parametrize("group, params", TEXTURE_CASES, ids=lambda v: str(v).replace(" ", ""))
@pytest.mark.parametrize("shape", [(61, 83), (20, 13)])
def test_texture_groups_equal_the_whole_image_reference_at_every_pixel(group, params, shape):
    """Per-sample windows == whole-image filtering sampled at the pixels, image border rows/columns included
    (windows wider than the image reflect more than once)."""
    rng = np.random.default_rng(30 + len(TEXTURE_CASES) * shape[1] + TEXTURE_CASES.index((group, params)))
    gray = _texture_gray(rng, *shape)
    rows, cols = _sample_pixels(rng, shape, min(300, shape[0] * shape[1] // 2))
    fast = getattr(texture, f"{group}_features")(gray, *params, rows, cols)
    reference = globals()[f"_reference_{group}"](gray, *params, rows, cols)
    assert fast.shape == reference.shape == (rows.size, reference.shape[1]) and fast.dtype == np.float32
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-5)


@pytest.mark.parametrize("window", [4, 16, 32])  # power-of-two patches: the flat mean is exact
def test_fourier_of_a_flat_patch_is_zero_and_of_a_nearly_flat_one_the_reference(window):
    rng = np.random.default_rng(33)
    gray = rng.integers(0, 256, (90, 90)).astype(np.float32) / 255.0
    gray[20:60, 20:60] = 90 / 255.0
    gray[22, 22] = 91 / 255.0  # one gray level up: patches holding it are nearly flat
    rows, cols = np.mgrid[20:45, 20:45].reshape(2, -1)
    fast = texture.fourier_features(gray, window, 6, rows, cols)
    reference = _reference_fourier(gray, window, 6, rows, cols)
    np.testing.assert_allclose(fast, reference, rtol=0, atol=1e-5)
    flat = np.all(reference == 0, axis=1)
    assert 0 < flat.sum() < flat.size
    assert np.all(fast[flat] == 0) and np.allclose(fast[~flat].sum(axis=1), 1.0, atol=1e-5)


def test_texture_of_a_pixel_subset_equals_the_same_pixels_of_the_whole_image_set():
    rng = np.random.default_rng(31)
    gray = _texture_gray(rng, 70, 90)
    every = np.arange(gray.size)
    rows, cols = every // 90, every % 90
    some = rng.choice(gray.size, 250, replace=False)
    for group, params in TEXTURE_CASES:
        function = getattr(texture, f"{group}_features")
        np.testing.assert_array_equal(function(gray, *params, rows[some], cols[some]),
                                      function(gray, *params, rows, cols)[some])
        assert function(gray, *params, rows[:0], cols[:0]).shape[0] == 0


def test_window_chunks_do_not_change_the_texture(monkeypatch):
    rng = np.random.default_rng(32)
    gray = _texture_gray(rng, 40, 50)
    rows, cols = _sample_pixels(rng, gray.shape, 500)
    whole = {case: getattr(texture, f"{case[0]}_features")(gray, *case[1], rows, cols) for case in TEXTURE_CASES}
    monkeypatch.setattr(texture, "_WINDOW_CHUNK_SLOTS", 1000)
    monkeypatch.setattr(texture, "_FFT_CHUNK", 7)
    for (group, params), expected in whole.items():
        np.testing.assert_array_equal(getattr(texture, f"{group}_features")(gray, *params, rows, cols), expected)


def test_texture_work_arrays_kept_from_image_to_image_change_nothing():
    """One extractor over images of two sizes, in turn: each frame's texture equals a fresh extractor's."""
    rng = np.random.default_rng(34)
    config = FeatureConfig(groups=("texture",), normalisation="none", lbp_radius=1.5, lbp_points=12)
    kept = FeatureExtractor(config)
    for height, width in ((40, 56), (40, 56), (33, 47), (40, 56)):
        image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
        image[: height // 2] = cv2.GaussianBlur(image[: height // 2], (0, 0), 1.5)
        n = 300
        uv = np.column_stack([rng.uniform(-0.5, width - 0.5, n), rng.uniform(-0.5, height - 0.5, n)])
        cloud = _cloud(rng.uniform(0, 1, (n, 3)), uv=uv)
        fresh = FeatureExtractor(config).feature_matrix(cloud, image)
        np.testing.assert_array_equal(kept.feature_matrix(cloud, image), fresh)


def _texture_image(rng: np.random.Generator, size: int = 160) -> np.ndarray:
    """Left half: elongated, oriented grass-like stripes; right half: isotropic blotches of similar contrast."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    angle = np.deg2rad(70.0)
    phase = rng.uniform(0, 2 * np.pi)
    stripes = 0.5 + 0.35 * np.sin(2 * np.pi * (xx * np.cos(angle) + yy * np.sin(angle)) / 6.0 + phase)
    stripes += rng.normal(0, 0.03, stripes.shape)
    blobs = cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), 3.0)
    blobs = 0.5 + 0.35 * blobs / np.abs(blobs).max()
    gray = np.where(xx < size / 2, stripes, blobs)
    gray8 = (np.clip(gray, 0, 1) * 255).astype(np.uint8)
    return np.stack([gray8 // 2, gray8, gray8 // 3], axis=2)


def _nearest_mean_accuracy(X: np.ndarray, y: np.ndarray) -> float:
    """Train a nearest-class-mean rule (standardised) on even rows, test on odd rows."""
    mu, sd = X[::2].mean(axis=0), X[::2].std(axis=0) + 1e-9
    Z = (X - mu) / sd
    means = np.stack([Z[::2][y[::2] == c].mean(axis=0) for c in (0, 1)])
    predicted = np.argmin(((Z[1::2, None, :] - means[None]) ** 2).sum(axis=2), axis=1)
    return float(np.mean(predicted == y[1::2]))


@pytest.mark.parametrize("group", ["gray", "hog", "fourier", "laws", "lbp"])
def test_texture_groups_separate_stripes_from_blotches(group):
    rng = np.random.default_rng(6)
    image = _texture_image(rng)
    size = image.shape[0]
    n = 600
    margin = 12
    side = rng.integers(0, 2, n)  # 0 stripes (left), 1 blotches (right)
    u = np.where(side == 0, rng.uniform(margin, size / 2 - margin, n), rng.uniform(size / 2 + margin, size - margin, n))
    v = rng.uniform(margin, size - margin, n)
    cloud = _cloud(rng.uniform(0, 1, (n, 3)), uv=np.column_stack([u, v]))
    extractor = FeatureExtractor(FeatureConfig(groups=(group,), normalisation="none"))
    X = extractor.feature_matrix(cloud, image)
    assert np.all(np.isfinite(X))
    if group == "gray":
        # same mean brightness by construction: what separates is the window variance, not brightness
        assert abs(np.median(X[side == 0, 0]) - np.median(X[side == 1, 0])) < 0.1
    assert _nearest_mean_accuracy(X, side) >= 0.9
    if group == "hog":
        # stripes put their gradient energy into one orientation: the dominant bin is much stronger
        dominance = X.max(axis=1) / (X.sum(axis=1) + 1e-9)
        assert np.median(dominance[side == 0]) > 1.5 * np.median(dominance[side == 1])


def test_texture_windows_are_centred_on_the_pixel():
    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, (50, 60, 3), dtype=np.uint8)
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    pixels = np.array([[20, 30], [10, 12], [40, 45]])  # (u, v) = (col, row)
    cloud = _cloud(np.zeros((3, 3)), uv=pixels.astype(float))
    extractor = FeatureExtractor(FeatureConfig(groups=("gray",), gray_window=7, normalisation="none"))
    X = extractor.feature_matrix(cloud, image)
    for i, (col, row) in enumerate(pixels):
        window = gray[row - 3 : row + 4, col - 3 : col + 4]
        assert X[i, 0] == pytest.approx(window.mean(), abs=1e-5)
        assert X[i, 1] == pytest.approx(window.var(), abs=1e-5)


def test_lbp_histogram_matches_a_direct_computation_on_integer_offsets():
    """With radius 1 and 4 points the samples fall on pixels: compare with codes computed by slicing."""
    rng = np.random.default_rng(8)
    image = rng.integers(0, 256, (40, 40, 3), dtype=np.uint8)
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    cloud = _cloud(np.zeros((1, 3)), uv=np.array([[20.0, 18.0]]))
    config = FeatureConfig(groups=("lbp",), lbp_points=4, lbp_radius=1.0, lbp_window=5, normalisation="none")
    X = FeatureExtractor(config).feature_matrix(cloud, image)
    counts = np.zeros(6)
    for r in range(16, 21):
        for c in range(18, 23):
            centre = gray[r, c]
            bits = [gray[r, c + 1], gray[r - 1, c], gray[r, c - 1], gray[r + 1, c]]  # angles 0, 90, 180, 270
            bits = [b >= centre - 1.0 / 512 for b in bits]
            transitions = sum(bits[p] != bits[p - 1] for p in range(4))
            counts[sum(bits) if transitions <= 2 else 5] += 1
    np.testing.assert_allclose(X[0], counts / 25.0, atol=1e-5)


def test_fourier_histogram_puts_a_sinusoid_into_its_ring():
    window, bins = 16, 4
    yy, xx = np.mgrid[0:64, 0:64]
    for period, ring in ((8.0, 1), (2.5, 3)):  # frequency 0.125 -> ring 1 of [0, .125, .25, .375, .5]; 0.4 -> 3
        gray8 = (127 + 100 * np.sin(2 * np.pi * xx / period)).astype(np.uint8)
        image = np.repeat(gray8[:, :, None], 3, axis=2)
        cloud = _cloud(np.zeros((1, 3)), uv=np.array([[32.0, 32.0]]))
        config = FeatureConfig(groups=("fourier",), fourier_window=window, fourier_bins=bins, normalisation="none")
        X = FeatureExtractor(config).feature_matrix(cloud, image)
        assert np.argmax(X[0]) == ring
        assert X[0].sum() == pytest.approx(1.0, abs=1e-5)
        assert X[0, ring] > 0.6


# ----------------------------------------------------------------------------- fields, missing values, config


def test_extract_preserves_fields_adds_float32_features_and_nan_for_missing_pixels():
    rng = np.random.default_rng(9)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    n = 400
    uv = np.column_stack([rng.uniform(0, 63, n), rng.uniform(0, 47, n)])
    uv[0] = np.nan
    uv[1] = [-3.0, 10.0]  # outside
    uv[2] = [64.0, 10.0]  # rounds to column 64: outside
    points = rng.uniform(0, 1, (n, 3)) * [1, 1, 0.05]
    cloud = _cloud(points, rgb=rng.integers(0, 256, (n, 3)), uv=uv)
    cloud["rgb"][3] = np.nan  # no colour
    extractor = FeatureExtractor(FeatureConfig(), colour_reference=colour_histogram([image]))
    out = extractor.extract(cloud, image)
    for name in DTYPE.names:
        np.testing.assert_array_equal(out[name], cloud[name])
    assert out.dtype.names[: len(DTYPE.names)] == DTYPE.names
    for name in extractor.feature_names:
        assert out.dtype[name] == np.float32
        feature_group(name)
    X = features_from_cloud(out, extractor.feature_names)
    texture = [i for i, name in enumerate(extractor.feature_names)
               if feature_group(name) not in ("range", "canopy", "colour")]
    colour = [i for i, name in enumerate(extractor.feature_names) if feature_group(name) == "colour"]
    assert np.all(np.isnan(X[:3][:, texture])) and np.all(np.isfinite(X[3:][:, texture]))
    assert np.all(np.isfinite(X[:3][:, colour]))  # colour comes from the rgb field
    assert np.all(np.isnan(X[3, colour]))
    assert np.all(np.isfinite(X[:, :5]))  # range features everywhere


def test_organized_cloud_keeps_its_shape_and_visible_zero_means_missing():
    rng = np.random.default_rng(10)
    image = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
    flat = _cloud(rng.uniform(0, 1, (60, 3)), uv=np.column_stack([rng.uniform(0, 39, 60), rng.uniform(0, 29, 60)]))
    from weedseg_ros.core.cloud import with_fields

    flat = with_fields(flat, {"visible": (np.arange(60) % 4 != 0).astype(np.uint8)})
    organized = flat.reshape(6, 10)
    extractor = FeatureExtractor(FeatureConfig(groups=("range", "colour", "gray"), normalisation="none"))
    out = extractor.extract(organized, image)
    assert out.shape == (6, 10)
    assert np.all(np.isnan(out["f_gray_mean"].reshape(-1)[::4]))
    assert np.all(np.isnan(out["f_colour_tgi"].reshape(-1)[::4]))
    assert np.all(np.isfinite(out["f_gray_mean"].reshape(-1)[1::4]))


def test_feature_names_are_stable_and_follow_the_canonical_group_order():
    a = FeatureExtractor(FeatureConfig(groups=("lbp", "range", "texture")))
    b = FeatureExtractor(FeatureConfig(groups=("range", "texture")))
    assert a.feature_names == b.feature_names
    assert a.groups == ("range", "gray", "hog", "fourier", "laws", "lbp")
    cfg = FeatureConfig(groups=("laws",), laws_masks=("E5L5", "S5S5"))
    assert FeatureExtractor(cfg).feature_names == ("f_laws_l5e5", "f_laws_s5s5")
    assert len(FeatureExtractor(FeatureConfig(groups=("hog",), hog_bins=12)).feature_names) == 12


def test_config_validation_and_dict_round_trip():
    with pytest.raises(ConfigError):
        FeatureConfig(groups=("range", "shape"))
    with pytest.raises(ConfigError):
        FeatureConfig(groups=())
    with pytest.raises(ConfigError):
        FeatureConfig(gray_window=8)
    with pytest.raises(ConfigError):
        FeatureConfig(laws_masks=("E5X5",))
    with pytest.raises(ConfigError):
        FeatureConfig(laws_masks=("E5L5", "L5E5"))
    with pytest.raises(ConfigError):
        FeatureConfig(k_neighbours=2)
    config = replace(FeatureConfig(), hog_bins=9, groups=("range", "hog"))
    assert feature_config_from_dict(feature_config_to_dict(config)) == config
    with pytest.raises(ConfigError):
        feature_config_from_dict({"bogus": 1})
    with pytest.raises(ConfigError):
        FeatureExtractor(FeatureConfig(), colour_reference=np.ones((3, 100)))


def test_bad_inputs_raise_typed_errors():
    cloud = _cloud(np.zeros((5, 3)), uv=np.zeros((5, 2)))
    with pytest.raises(ImageFormatError):
        FeatureExtractor(FeatureConfig(groups=("hog",))).feature_matrix(cloud, None)
    with pytest.raises(ImageFormatError):
        FeatureExtractor(FeatureConfig(groups=("hog",))).feature_matrix(cloud, np.zeros((4, 4), np.uint8))
    with pytest.raises(PointCloudFormatError):
        _range_only().feature_matrix(cloud[["x", "y", "z"]])
    with pytest.raises(PointCloudFormatError):
        FeatureExtractor(FeatureConfig(groups=("gray",))).feature_matrix(cloud[["x", "y", "z"]],
                                                                          np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(PointCloudFormatError):
        _range_only().feature_matrix(np.zeros(3))
    with pytest.raises(PointCloudFormatError):
        features_from_cloud(cloud, ["f_range_height"])
    empty = _range_only().extract(cloud[:0])
    assert empty.shape == (0,) and "f_range_curvature" in empty.dtype.names


def test_features_do_not_depend_on_point_order():
    rng = np.random.default_rng(11)
    image = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    n = 300
    cloud = _cloud(rng.uniform(0, 1, (n, 3)), rgb=rng.integers(0, 256, (n, 3)),
                   uv=np.column_stack([rng.uniform(0, 49, n), rng.uniform(0, 39, n)]))
    extractor = FeatureExtractor(FeatureConfig(), colour_reference=colour_histogram([image]))
    order = rng.permutation(n)
    np.testing.assert_allclose(extractor.feature_matrix(cloud[order], image),
                               extractor.feature_matrix(cloud, image)[order], rtol=1e-5, atol=1e-6)


def test_the_image_is_needed_exactly_by_the_groups_that_read_it_and_the_stage_subscribes_it_then():
    from weedseg_ros.core.stages.features import FeatureStage

    rng = np.random.default_rng(5)
    image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    cloud = _cloud(_field_cloud(rng, 400, 100), rgb=rng.integers(0, 256, (500, 3)),
                   uv=np.column_stack([rng.uniform(0, 63, 500), rng.uniform(0, 47, 500)]))
    reference = colour_histogram([image])
    for groups, normalisation, needed in ((("range",), "histogram", False), (("range", "colour"), "none", False),
                                          (("range", "colour"), "histogram", True), (("range", "blob"), "none", True),
                                          (("gray",), "none", True)):
        extractor = FeatureExtractor(FeatureConfig(groups=groups, normalisation=normalisation), colour_reference=reference)
        assert extractor.needs_image is needed and FeatureStage(extractor).needs_image is needed, (groups, normalisation)
        if needed:
            with pytest.raises(ImageFormatError):
                extractor.feature_matrix(cloud)
        else:  # without the image: the same features as with it
            np.testing.assert_array_equal(extractor.feature_matrix(cloud), extractor.feature_matrix(cloud, image))
