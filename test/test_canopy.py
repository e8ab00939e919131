"""Canopy (plant-scale) features: a brute-force reference, a plant of known size, subsets, tiles, the extractor."""

from __future__ import annotations

import numpy as np
import pytest

from weedseg_ros.core.canopy import BLOB_NAMES, CANOPY_NAMES, _TILE, blob_features, canopy_features
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor
from weedseg_ros.errors import ConfigError, ImageFormatError

SETTINGS = dict(cell=0.01, radius=0.05, ground_radius=0.12, min_height=0.01)


def _reference(points: np.ndarray, rows: np.ndarray, cell: float, radius: float, ground_radius: float,
               min_height: float) -> np.ndarray:
    """Per query point, straight from the definitions: squares of cells around the point's cell, plain means."""
    cells = np.floor(points[:, :2] / cell).astype(np.int64)
    z = points[:, 2]

    def within(key: np.ndarray, r: float) -> np.ndarray:
        return np.max(np.abs(cells - key), axis=1) <= np.floor(r / cell + 1e-9)

    out = []
    for row in rows:
        disc = within(cells[row], radius)
        ground = z[within(cells[row], ground_radius)].mean()
        raised = [z[i] > z[within(cells[i], ground_radius)].mean() + min_height for i in np.flatnonzero(disc)]
        out.append((z[disc].mean(), z[disc].mean() - ground, z[disc].std(), np.mean(raised)))
    return np.array(out, np.float32)


def _field(rng: np.random.Generator, n_soil: int, x_span: float = 1.0) -> np.ndarray:
    soil = np.column_stack([rng.uniform(-0.3, x_span, n_soil), rng.uniform(-0.4, 0.4, n_soil),
                            rng.normal(0.0, 0.002, n_soil)])
    angle, dist = rng.uniform(0, 2 * np.pi, 800), 0.08 * np.sqrt(rng.uniform(0, 1, 800))
    plant = np.column_stack([0.3 + dist * np.cos(angle), 0.1 + dist * np.sin(angle), 0.06 * (1 - dist / 0.08)])
    hidden = np.hypot(soil[:, 0] - 0.3, soil[:, 1] - 0.1) < 0.08  # under the leaves: no return
    return np.vstack([soil[~hidden], plant])


def test_canopy_features_equal_the_brute_force_reference():
    rng = np.random.default_rng(7)
    points = _field(rng, 3000)
    rows = rng.choice(points.shape[0], 150, replace=False)
    got = canopy_features(points, rows, **SETTINGS)
    np.testing.assert_allclose(got, _reference(points, rows, **SETTINGS), rtol=0, atol=1e-6)


def test_a_plant_of_known_size_on_noisy_soil():
    rng = np.random.default_rng(8)
    points = _field(rng, 20000)
    points[:, 2] += rng.normal(0.0, 0.02, points.shape[0])  # range noise as large as a seedling is tall
    n = points.shape[0]
    distance = np.hypot(points[-800:, 0] - 0.3, points[-800:, 1] - 0.1)
    centre, leaf_tip = n - 800 + int(np.argmin(distance)), n - 800 + int(np.argmax(distance))
    far = int(np.argmin(np.hypot(points[:-800, 0] - 0.8, points[:-800, 1] + 0.3)))
    mean, relief, std, cover = canopy_features(points, np.array([centre, leaf_tip, far]), **SETTINGS).T
    # a 6 cm cone over the +-5 cm square: mean distance from the centre 0.765 x 5 cm, mean height 3.1 cm; the
    # low leaf tip still sees its plant within the square; soil far away sees only soil
    assert mean[0] == pytest.approx(0.06 * (1 - 0.765 * 0.05 / 0.08), abs=0.005)
    assert mean[1] > 0.01 and abs(mean[2]) < 0.01
    assert relief[0] > 0.015 and abs(relief[2]) < 0.01
    assert std[0] > std[2]
    assert cover[0] > 0.6 and cover[2] < 0.4  # P(N(0, 2 cm) > 1 cm) = 0.31 on bare soil


def test_a_constant_offset_moves_only_the_mean():
    rng = np.random.default_rng(9)
    points = _field(rng, 5000)
    rows = np.arange(0, points.shape[0], 13)
    base = canopy_features(points, rows, **SETTINGS)
    shifted = canopy_features(points + [0.0, 0.0, 0.25], rows, **SETTINGS)
    np.testing.assert_allclose(shifted[:, 0], base[:, 0] + 0.25, atol=1e-6)
    np.testing.assert_allclose(shifted[:, 1:], base[:, 1:], atol=2e-5)


def test_subsets_and_tiles_do_not_change_a_points_features():
    rng = np.random.default_rng(10)
    points = _field(rng, 40000, x_span=2.5 * _TILE * SETTINGS["cell"])  # several tiles, negative cells too
    points[:, :2] -= 1.0
    rows = np.arange(points.shape[0])
    full = canopy_features(points, rows, **SETTINGS)
    assert np.all(np.isfinite(full))
    part = rng.choice(rows, 500, replace=False)
    np.testing.assert_array_equal(canopy_features(points, part, **SETTINGS), full[part])
    near_edge = np.flatnonzero(np.abs(np.mod(points[:, 0] / SETTINGS["cell"], _TILE)) < 3)
    assert near_edge.size > 0
    np.testing.assert_allclose(canopy_features(points, near_edge, **SETTINGS),
                               _reference(points, near_edge[:40], **SETTINGS).tolist() + full[near_edge[40:]].tolist(),
                               atol=1e-6)


def test_empty_query_and_bad_settings():
    points = np.zeros((5, 3))
    assert canopy_features(points, np.zeros(0, np.int64), **SETTINGS).shape == (0, len(CANOPY_NAMES))
    with pytest.raises(ConfigError):
        canopy_features(points, np.arange(5), **dict(SETTINGS, cell=0.0))


def test_extractor_canopy_group_names_rows_and_missing_points():
    rng = np.random.default_rng(11)
    points = _field(rng, 3000)
    cloud = np.zeros(points.shape[0], [("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4")])
    cloud["x"], cloud["y"], cloud["z"] = points.T
    cloud["x"][:5] = np.nan
    extractor = FeatureExtractor(FeatureConfig(
        groups=("canopy", "range"), canopy_cell=SETTINGS["cell"], canopy_radius=SETTINGS["radius"],
        canopy_ground_radius=SETTINGS["ground_radius"], canopy_min_height=SETTINGS["min_height"]))
    assert extractor.feature_names[5:] == tuple(f"f_canopy_{name}" for name in CANOPY_NAMES)
    matrix = extractor.feature_matrix(cloud)
    assert np.all(np.isnan(matrix[:5, 5:])) and np.all(np.isfinite(matrix[5:, 5:]))
    finite = np.column_stack([cloud["x"], cloud["y"], cloud["z"]])[5:]
    np.testing.assert_array_equal(matrix[5:, 5:], canopy_features(finite, np.arange(finite.shape[0]), **SETTINGS))
    rows = np.array([0, 7, 100, 2000])
    np.testing.assert_array_equal(extractor.feature_matrix(cloud, rows=rows), matrix[rows])


# ------------------------------------------------------------------------------------------------- blob

SOIL_RGB, LEAF_RGB, GRASS_RGB = (120, 90, 60), (60, 140, 40), (110, 150, 40)


def _scene() -> np.ndarray:
    """Soil with a round leaf (radius 20 px at row 40, col 50) and a small grass-coloured square."""
    image = np.empty((96, 128, 3), np.uint8)
    image[:] = SOIL_RGB
    rows, cols = np.mgrid[:96, :128]
    image[(rows - 40) ** 2 + (cols - 50) ** 2 <= 20 ** 2] = LEAF_RGB
    image[70:76, 100:106] = GRASS_RGB
    return image


def test_blob_features_of_a_leaf_and_a_small_weed_by_construction():
    image = _scene()
    rows, cols = np.mgrid[:96, :128]
    leaf = (rows - 40) ** 2 + (cols - 50) ** 2 <= 20 ** 2
    area, depth, cover, red, green = blob_features(
        image, np.array([40, 72, 10, 40]), np.array([50, 102, 120, 75]), window=41).T
    assert area[0] == pytest.approx(np.log1p(leaf.sum())) and area[1] == pytest.approx(np.log1p(36))
    assert area[2] == area[3] == 0.0  # soil
    assert depth[0] == pytest.approx(np.sqrt(401), abs=1e-3) and depth[1] == pytest.approx(3.0, abs=0.5) and depth[2] == 0.0
    assert cover[0] == pytest.approx(leaf[20:61, 30:71].mean())
    assert red[0] == pytest.approx(60 / 240, abs=1e-6) and green[0] == pytest.approx(140 / 240, abs=1e-6)
    assert red[1] == pytest.approx(110 / 300, abs=1e-6)  # the grass colour, only vegetation pixels count
    assert red[3] == pytest.approx(60 / 240, abs=1e-6)  # on soil beside the leaf: the leaf's colour
    assert cover[2] == 0.0 and red[2] == green[2] == pytest.approx(1 / 3)  # no vegetation in the window


def test_blob_window_reflects_at_the_image_border():
    image = _scene()
    _, _, cover, _, _ = blob_features(image, np.array([0]), np.array([50]), window=41).T
    rows, cols = np.mgrid[:96, :128]
    leaf = ((rows - 40) ** 2 + (cols - 50) ** 2 <= 20 ** 2).astype(np.float64)
    reflected = np.pad(leaf, 20, mode="reflect")  # numpy's reflect is cv2's BORDER_REFLECT_101
    assert cover[0] == pytest.approx(reflected[0:41, 50:91].mean())


def test_extractor_blob_group_needs_the_image_and_samples_the_pixels():
    image = _scene()
    cloud = np.zeros(4, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("u", "f4"), ("v", "f4")])
    cloud["u"] = [50.2, 101.6, 500.0, np.nan]  # the last two have no pixel
    cloud["v"] = [39.7, 72.4, 10.0, 5.0]
    extractor = FeatureExtractor(FeatureConfig(groups=("blob",), normalisation="none"))
    assert extractor.feature_names == tuple(f"f_blob_{name}" for name in BLOB_NAMES)
    matrix = extractor.feature_matrix(cloud, image)
    np.testing.assert_array_equal(matrix[:2], blob_features(image, np.array([40, 72]), np.array([50, 102]), 41))
    assert np.all(np.isnan(matrix[2:]))
    with pytest.raises(ImageFormatError):
        extractor.feature_matrix(cloud)
