"""Spatial smoothing of labels (core/smoothing.py): k-NN vote and plant-component vote."""

from __future__ import annotations

import numpy as np
import pytest

from weedseg_ros.core.labels import CROP, NO_LABEL, SOIL, UNKNOWN, WEED
from weedseg_ros.core.smoothing import SmoothingConfig, component_vote, knn_vote, smooth_labels
from weedseg_ros.errors import ConfigError


def _blob(rng: np.random.Generator, centre: tuple[float, float, float], n: int, spread: float) -> np.ndarray:
    return np.asarray(centre) + rng.uniform(-spread, spread, size=(n, 3))


def test_knn_vote_corrects_isolated_mislabel_inside_a_blob() -> None:
    rng = np.random.default_rng(0)
    xyz = _blob(rng, (0.0, 0.0, 0.3), 400, 0.1)
    labels = np.full(400, CROP, np.uint8)
    inside = np.argmin(np.linalg.norm(xyz - (0.0, 0.0, 0.3), axis=1))
    labels[inside] = WEED
    confidence = np.full(400, 0.8, np.float32)
    confidence[inside] = 0.9  # even a confident isolated call is outvoted by 15 neighbours
    out, conf = knn_vote(xyz, labels, confidence, k=16)
    assert out[inside] == CROP
    assert np.all(out == CROP)
    assert conf[inside] == pytest.approx(1.0 - 0.9 / (0.9 + 15 * 0.8), abs=1e-6)


def test_knn_vote_keeps_a_genuine_small_weed_cluster() -> None:
    rng = np.random.default_rng(1)
    soil = np.column_stack([rng.uniform(-0.5, 0.5, 2000), rng.uniform(-0.5, 0.5, 2000), np.zeros(2000)])
    weed = _blob(rng, (0.0, 0.0, 0.05), 12, 0.01)  # 12 points >= k/2 for k = 16, tightly packed
    xyz = np.vstack([soil, weed])
    labels = np.concatenate([np.full(2000, SOIL, np.uint8), np.full(12, WEED, np.uint8)])
    confidence = np.full(labels.size, 0.8, np.float32)
    out, _ = knn_vote(xyz, labels, confidence, k=16, radius=0.05)
    assert np.all(out[2000:] == WEED)
    # ... while a single stray weed point in the soil is removed.
    labels[5] = WEED
    out, _ = knn_vote(xyz, labels, confidence, k=16, radius=0.05)
    assert out[5] == SOIL


def test_knn_vote_respects_confidences() -> None:
    # A point whose neighbours are all barely confident keeps its own confident label.
    xyz = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    labels = np.array([WEED, CROP, CROP, CROP], np.uint8)
    out, _ = knn_vote(xyz, labels, np.array([0.95, 0.2, 0.2, 0.2]), k=4)
    assert out[0] == WEED
    out, _ = knn_vote(xyz, labels, np.array([0.5, 0.9, 0.9, 0.9]), k=4)
    assert out[0] == CROP


def test_unknown_and_unlabelled_points_neither_vote_nor_change() -> None:
    xyz = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01], [0.01, 0.01, 0]])
    labels = np.array([UNKNOWN, NO_LABEL, WEED, CROP, CROP], np.uint8)
    confidence = np.array([0.0, 0.0, 0.9, 0.9, 0.9], np.float32)
    out, conf = knn_vote(xyz, labels, confidence, k=5)
    assert out[0] == UNKNOWN and out[1] == NO_LABEL and conf[0] == 0.0
    assert out[2] == CROP  # two crop votes of 0.9 against one weed vote of 0.9
    out, _ = component_vote(xyz, labels, confidence, radius=0.05, weed_share=0.5)
    assert out[0] == UNKNOWN and out[1] == NO_LABEL


def test_component_vote_turns_weed_looking_foliage_of_a_crop_plant_into_crop() -> None:
    rng = np.random.default_rng(2)
    crop = _blob(rng, (0.0, 0.0, 0.3), 600, 0.15)
    skirt = np.column_stack([rng.uniform(-0.15, 0.15, 80), np.full(80, -0.16), rng.uniform(0.15, 0.2, 80)])
    weed = _blob(rng, (0.6, 0.0, 0.05), 40, 0.03)  # separated from the crop by 0.4 m of soil
    xyz = np.vstack([crop, skirt, weed])
    labels = np.concatenate([np.full(600, CROP), np.full(80, WEED), np.full(40, WEED)]).astype(np.uint8)
    confidence = np.full(labels.size, 0.8, np.float32)
    out, conf = component_vote(xyz, labels, confidence, radius=0.05, weed_share=0.6)
    assert np.all(out[:680] == CROP)
    assert np.all(out[680:] == WEED)
    assert conf[600] == pytest.approx(600 / 680, abs=1e-5)
    assert conf[700] == pytest.approx(1.0, abs=1e-6)


def test_component_vote_weed_share_threshold() -> None:
    xyz = np.column_stack([np.arange(10) * 0.01, np.zeros(10), np.zeros(10)])  # one chain of 10 points
    labels = np.array([WEED] * 6 + [CROP] * 4, np.uint8)
    confidence = np.ones(10, np.float32)
    out, _ = component_vote(xyz, labels, confidence, radius=0.015, weed_share=0.5)
    assert np.all(out == WEED)
    out, _ = component_vote(xyz, labels, confidence, radius=0.015, weed_share=0.7)
    assert np.all(out == CROP)
    # Confidence-weighted: confident crop votes outweigh more numerous unsure weed votes.
    confidence = np.array([0.3] * 6 + [0.9] * 4, np.float32)
    out, _ = component_vote(xyz, labels, confidence, radius=0.015, weed_share=0.5)
    assert np.all(out == CROP)
    # Soil points never join or change a plant object.
    labels[0] = SOIL
    out, _ = component_vote(xyz, labels, np.ones(10), radius=0.015, weed_share=0.5)
    assert out[0] == SOIL


def test_smooth_labels_runs_both_steps_and_leaves_inputs_alone() -> None:
    rng = np.random.default_rng(3)
    xyz = _blob(rng, (0.0, 0.0, 0.3), 300, 0.1)
    labels = np.full(300, CROP, np.uint8)
    labels[:100] = WEED  # a third of one connected plant: the object stays crop
    confidence = np.full(300, 0.7, np.float32)
    before = labels.copy()
    out, conf = smooth_labels(xyz, labels, confidence, SmoothingConfig(knn_neighbours=8, component_radius=0.05))
    assert np.array_equal(labels, before)
    assert np.all(out == CROP) and out.dtype == np.uint8 and conf.dtype == np.float32
    off = SmoothingConfig(knn_neighbours=0, component_radius=0.0)
    assert not off.active
    out, _ = smooth_labels(xyz, labels, confidence, off)
    assert np.array_equal(out, labels)


def test_non_finite_points_are_left_alone_and_inputs_checked() -> None:
    xyz = np.array([[0.0, 0, 0], [np.nan, 0, 0], [0.01, 0, 0]])
    labels = np.array([CROP, WEED, CROP], np.uint8)
    out, _ = smooth_labels(xyz, labels, np.ones(3), SmoothingConfig(knn_neighbours=3, component_radius=0.05))
    assert out[1] == WEED
    with pytest.raises(ConfigError):
        smooth_labels(xyz[:, :2], labels, np.ones(3), SmoothingConfig())
    with pytest.raises(ConfigError):
        smooth_labels(xyz, labels[:2], np.ones(3), SmoothingConfig())


@pytest.mark.parametrize("changes", [{"knn_neighbours": -1}, {"knn_radius": -0.1}, {"component_radius": 2.0},
                                     {"weed_share": 1.5}, {"weed_share": 0.0}])
def test_config_validation(changes: dict) -> None:
    with pytest.raises(ConfigError):
        SmoothingConfig(**changes)
