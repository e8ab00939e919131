"""Feature extraction: geometry by derivation, colour indices by hand, histogram matching, texture separation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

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
)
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
    extractor = FeatureExtractor(FeatureConfig(groups=("colour",)), colour_reference=reference)
    from_field = extractor.feature_matrix(cloud, image)
    lut = histogram_matching_lut(image, reference)
    matched = np.stack([lut[c][pixel_rgb[:, c]] for c in range(3)], axis=1)
    np.testing.assert_allclose(from_field, colour_features(matched, 0.02, 5.0), atol=1e-6)
    no_rgb = cloud[["x", "y", "z", "intensity", "u", "v"]]
    np.testing.assert_allclose(extractor.feature_matrix(no_rgb, image), from_field, atol=1e-6)
    unmatched = FeatureExtractor(FeatureConfig(groups=("colour",), histogram_matching=False), reference)
    np.testing.assert_allclose(unmatched.feature_matrix(cloud), colour_features(pixel_rgb, 0.02, 5.0), atol=1e-6)


# ---------------------------------------------------------------------------------------------- texture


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
    extractor = FeatureExtractor(FeatureConfig(groups=(group,), histogram_matching=False))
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
    extractor = FeatureExtractor(FeatureConfig(groups=("gray",), gray_window=7, histogram_matching=False))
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
    config = FeatureConfig(groups=("lbp",), lbp_points=4, lbp_radius=1.0, lbp_window=5, histogram_matching=False)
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
        config = FeatureConfig(groups=("fourier",), fourier_window=window, fourier_bins=bins, histogram_matching=False)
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
    texture = [i for i, name in enumerate(extractor.feature_names) if feature_group(name) not in ("range", "colour")]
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
    extractor = FeatureExtractor(FeatureConfig(groups=("range", "colour", "gray"), histogram_matching=False))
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
