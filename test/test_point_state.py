"""Tests of weedseg_ros.core.point_state and the stages that keep per-point state (no ROS).

A point keeps its label across frames, observations are fused, the state is dropped with the point, a
clock jump resets it; the features and the class of a point are computed only when an image observes it.
"""

from __future__ import annotations

import numpy as np
import pytest

from weedseg_ros.core.features import FeatureConfig, FeatureExtractor
from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.core.point_state import LabelFusion, ObservationConfig, ObservationTracker, pixel_margin
from weedseg_ros.core.stages.classification import ClassificationConfig, ClassificationStage
from weedseg_ros.core.stages.features import FeatureStage
from weedseg_ros.core.smoothing import SmoothingConfig
from weedseg_ros.errors import ConfigError, InputRejected, PointCloudFormatError

S = 1_000_000_000


def ids(*values: int) -> np.ndarray:
    return np.array(values, np.uint32)


# -- observations ------------------------------------------------------------------------------------------
def test_pixel_margin_is_the_distance_to_the_nearest_border_and_nan_where_not_visible() -> None:
    margin = pixel_margin(np.array([0.0, 10.0, 630.0, 320.0, np.nan]), np.array([5.0, 100.0, 240.0, 470.0, 1.0]),
                          np.array([1, 1, 1, 1, 1], bool), 640, 480)
    np.testing.assert_allclose(margin[:4], [0.0, 10.0, 9.0, 9.0])
    assert np.isnan(margin[4])
    hidden = pixel_margin(np.array([100.0]), np.array([100.0]), np.array([False]), 640, 480)
    assert np.isnan(hidden[0])


def test_a_point_is_observed_at_its_first_good_view_and_once_more_at_a_better_one() -> None:
    tracker = ObservationTracker(ObservationConfig(min_margin=8.0, better_margin=48.0))
    nan = np.nan
    # frame 1: point 1 too near the border, point 2 seen well enough, point 3 not visible
    assert tracker.select(ids(1, 2, 3), np.array([3.0, 10.0, nan], np.float32)).tolist() == [False, True, False]
    # frame 2: point 1 now inside (first view), 2 no better, 3 seen at a good view at once
    assert tracker.select(ids(1, 2, 3), np.array([20.0, 30.0, 60.0], np.float32)).tolist() == [True, False, True]
    # frame 3: 1 and 2 reach the better view; 3 already had it
    assert tracker.select(ids(1, 2, 3), np.array([50.0, 100.0, 200.0], np.float32)).tolist() == [True, True, False]
    # frame 4: nobody again: at most two observations each
    assert not tracker.select(ids(1, 2, 3), np.array([200.0, 200.0, 200.0], np.float32)).any()


def test_first_view_only_when_better_margin_is_zero() -> None:
    tracker = ObservationTracker(ObservationConfig(min_margin=8.0, better_margin=0.0))
    assert tracker.select(ids(1), np.array([10.0], np.float32)).tolist() == [True]
    assert tracker.select(ids(1), np.array([200.0], np.float32)).tolist() == [False]


def test_the_observation_state_is_dropped_with_the_point_and_reset_forgets_all() -> None:
    tracker = ObservationTracker()
    tracker.select(ids(1, 2), np.array([100.0, 100.0], np.float32))
    assert len(tracker) == 2
    tracker.select(ids(2, 3), np.array([np.nan, np.nan], np.float32))  # point 1 left the buffer
    assert len(tracker) == 2
    # point 1 comes back (an id is never reused while it lives, so this is only the state's bookkeeping):
    # it is new to the tracker and observed again
    assert tracker.select(ids(1), np.array([100.0], np.float32)).tolist() == [True]
    tracker.reset()
    assert len(tracker) == 0
    assert tracker.select(ids(1), np.array([100.0], np.float32)).tolist() == [True]


def test_observation_inputs_are_checked() -> None:
    with pytest.raises(PointCloudFormatError):
        ObservationTracker().select(ids(1, 2), np.array([1.0], np.float32))
    with pytest.raises(ConfigError):
        ObservationConfig(min_margin=10.0, better_margin=5.0)


# -- fusion ------------------------------------------------------------------------------------------------
def test_observations_are_fused_by_confidence_weighted_votes() -> None:
    fusion = LabelFusion()
    fusion.add(ids(7, 8), np.array([CROP, WEED]), np.array([0.9, 0.8]))
    labels, confidence, n_obs = fusion.fused(ids(7, 8, 9))
    assert labels.tolist() == [CROP, WEED, UNKNOWN] and n_obs.tolist() == [1, 1, 0]
    np.testing.assert_allclose(confidence, [0.9, 0.8, 0.0], atol=1e-6)
    fusion.add(ids(7, 8), np.array([CROP, CROP]), np.array([0.7, 0.6]))
    labels, confidence, n_obs = fusion.fused(ids(7, 8))
    assert labels.tolist() == [CROP, WEED] and n_obs.tolist() == [2, 2]  # 8: weed 0.8 beats crop 0.6
    np.testing.assert_allclose(confidence, [(0.9 + 0.7) / 2, 0.8 / 2], atol=1e-6)


def test_a_tie_goes_to_the_lower_class_code_crop_before_weed() -> None:
    fusion = LabelFusion()
    fusion.add(ids(1, 1), np.array([WEED, CROP]), np.array([0.5, 0.5]))
    labels, _, n_obs = fusion.fused(ids(1))
    assert labels.tolist() == [CROP] and n_obs.tolist() == [2]


def test_unknown_observations_add_nothing_and_points_leaving_the_buffer_are_forgotten() -> None:
    fusion = LabelFusion()
    fusion.add(ids(1, 2), np.array([UNKNOWN, SOIL]), np.array([0.0, 0.9]))
    labels, _, n_obs = fusion.fused(ids(1, 2))
    assert labels.tolist() == [UNKNOWN, SOIL] and n_obs.tolist() == [0, 1]
    fusion.fused(ids(3))  # 1 and 2 left the buffer
    assert len(fusion) == 0
    labels, _, n_obs = fusion.fused(ids(2))
    assert labels.tolist() == [UNKNOWN] and n_obs.tolist() == [0]


def test_fusion_is_vectorised_over_many_points() -> None:
    rng = np.random.default_rng(0)
    fusion = LabelFusion()
    point = rng.permutation(50_000).astype(np.uint32)
    label = rng.choice([SOIL, CROP, WEED], point.size)
    conf = rng.uniform(0.5, 1.0, point.size).astype(np.float32)
    fusion.add(point, label, conf)
    labels, confidence, n_obs = fusion.fused(np.sort(point))
    order = np.argsort(point)
    assert np.array_equal(labels, label[order]) and np.all(n_obs == 1)
    np.testing.assert_allclose(confidence, conf[order], rtol=1e-6)


# -- stages ------------------------------------------------------------------------------------------------
def coloured_buffer(point_ids: np.ndarray, u: np.ndarray, v: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """A coloured buffer as the colouriser publishes it: xyz, intensity, point_id, rgb, u, v, visible."""
    from weedseg_ros.core.colour import pack_rgb_float

    n = point_ids.size
    dtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("point_id", "<u4"), ("rgb", "<f4"),
             ("u", "<f4"), ("v", "<f4"), ("visible", "u1")]
    cloud = np.zeros(n, dtype)
    grid = np.arange(n)
    cloud["x"], cloud["y"] = (grid % 10) * 0.02, (grid // 10) * 0.02
    cloud["z"] = 0.01 * (grid % 3)
    cloud["point_id"] = point_ids
    cloud["rgb"] = pack_rgb_float(colours)
    cloud["u"], cloud["v"] = u, v
    cloud["visible"] = np.isfinite(u).astype(np.uint8)
    return cloud


def colour_model():
    """A nearest-centre model on ExG alone: green is crop, red-brown soil."""
    from weedseg_ros.core.classifier import KMeansClassifier
    from weedseg_ros.core.model_file import TrainedModel

    names = ("f_colour_exg",)
    classifier = KMeansClassifier(np.array([[-0.1], [0.5]]), np.array([SOIL, CROP]), np.zeros(1), np.ones(1))
    return TrainedModel(classifier=classifier, feature_names=names)


def test_feature_stage_features_only_the_observed_rows_with_the_whole_buffer_as_neighbourhood() -> None:
    extractor = FeatureExtractor(FeatureConfig(groups=("range", "colour"), normalisation="none", k_neighbours=4))
    stage = FeatureStage(extractor, ObservationConfig(min_margin=8.0, better_margin=48.0))
    n = 40
    green = np.tile([[40, 200, 40]], (n, 1)).astype(np.uint8)
    u = np.full(n, 100.0, np.float32)
    u[:10] = np.nan  # not in this image
    u[10:20] = 2.0  # too near the border
    buffer = coloured_buffer(np.arange(n, dtype=np.uint32), u, np.full(n, 100.0, np.float32), green)
    image = np.zeros((480, 640, 3), np.uint8)
    first = stage.process(buffer, image, 1 * S)
    assert sorted(first["point_id"].tolist()) == list(range(20, 40))
    whole = extractor.extract(buffer)  # the same features as featuring the whole buffer, on those rows
    for name in extractor.feature_names:
        np.testing.assert_array_equal(first[name], whole[name][20:40])
    again = stage.process(buffer, image, 2 * S)  # the same view: nothing new to observe
    assert again.size == 0 and set(again.dtype.names) >= set(first.dtype.names)


def colour_stages(on_warning=lambda reason, text: None) -> tuple[FeatureStage, ClassificationStage]:
    """The feature and classification stages of a colour-only model (no smoothing), warnings to ``on_warning``."""
    extractor = FeatureExtractor(FeatureConfig(groups=("colour",), normalisation="none"))
    return (FeatureStage(extractor, on_warning=on_warning),
            ClassificationStage(colour_model(), ClassificationConfig(), SmoothingConfig(component_radius=0.0),
                                on_warning=on_warning))


def test_a_point_keeps_its_label_across_frames_and_the_classified_cloud_is_the_buffer() -> None:
    features, classification = colour_stages()
    image = np.zeros((480, 640, 3), np.uint8)
    green = np.tile([[40, 200, 40]], (20, 1)).astype(np.uint8)
    in_view = np.full(20, 100.0, np.float32)
    buffer = coloured_buffer(np.arange(20, dtype=np.uint32), in_view, in_view, green)
    classified, _ = classification.classify(features.process(buffer, image, 1 * S), buffer, 1 * S)
    assert classified.size == 20 and classified["label"].tolist() == [CROP] * 20
    assert classified["n_obs"].tolist() == [1] * 20 and "point_id" in classified.dtype.names
    # the next frame: the image no longer sees points 0..9 (and they look like soil now: no effect), a new scan
    # brings 20..29 (in view)
    brown = np.tile([[120, 80, 60]], (30, 1)).astype(np.uint8)
    u = np.full(30, 100.0, np.float32)
    u[:10] = np.nan
    later = coloured_buffer(np.arange(30, dtype=np.uint32), u, np.full(30, 100.0, np.float32), brown)
    observed = features.process(later, image, 2 * S)
    assert sorted(observed["point_id"].tolist()) == list(range(20, 30))  # only the new points cost work
    classified, _ = classification.classify(observed, later, 2 * S)
    assert classified["label"].tolist() == [CROP] * 20 + [SOIL] * 10
    assert classified["n_obs"].tolist() == [1] * 30
    # points 0..9 leave the buffer: their state goes with them
    gone = coloured_buffer(np.arange(10, 30, dtype=np.uint32), np.full(20, np.nan, np.float32),
                           np.full(20, np.nan, np.float32), brown[:20])
    classified, _ = classification.classify(features.process(gone, image, 3 * S), gone, 3 * S)
    assert len(classification.fusion) == 20 and len(features.observations) == 20
    assert classified["label"].tolist() == [CROP] * 10 + [SOIL] * 10


def test_a_clock_jump_resets_the_per_point_state() -> None:
    warnings = []
    features, classification = colour_stages(lambda reason, text: warnings.append(reason))
    image = np.zeros((480, 640, 3), np.uint8)
    view = np.full(5, 100.0, np.float32)
    green = np.tile([[40, 200, 40]], (5, 1)).astype(np.uint8)
    buffer = coloured_buffer(np.arange(5, dtype=np.uint32), view, view, green)
    classification.classify(features.process(buffer, image, 100 * S), buffer, 100 * S)
    # a bag loop: the integrator restarts and gives the same ids to other points, which look like soil
    brown = np.tile([[120, 80, 60]], (5, 1)).astype(np.uint8)
    looped = coloured_buffer(np.arange(5, dtype=np.uint32), view, view, brown)
    observed = features.process(looped, image, 10 * S)
    assert observed.size == 5  # observed anew, not taken for the points seen before the jump
    classified, _ = classification.classify(observed, looped, 10 * S)
    assert classified["label"].tolist() == [SOIL] * 5 and classified["n_obs"].tolist() == [1] * 5
    assert warnings == ["clock_jump", "clock_jump"]


def test_observations_of_a_frame_without_its_buffer_are_fused_into_the_next_classified_cloud() -> None:
    features, classification = colour_stages()
    image = np.zeros((480, 640, 3), np.uint8)
    view = np.full(5, 100.0, np.float32)
    green = np.tile([[40, 200, 40]], (5, 1)).astype(np.uint8)
    buffer = coloured_buffer(np.arange(5, dtype=np.uint32), view, view, green)
    lost = features.process(buffer, image, 1 * S)  # the frame's coloured cloud never reaches the classifier
    assert classification.add_observations(lost, 1 * S) == 5
    again = features.process(buffer, image, 2 * S)
    assert again.size == 0  # observed already: the extractor does not send these points again
    classified, _ = classification.classify(again, buffer, 2 * S)
    assert classified["label"].tolist() == [CROP] * 5 and classified["n_obs"].tolist() == [1] * 5
    # after a clock jump (a bag loop) a late frame of the old run has the old run's ids: refused
    classification.classify(again[:0], buffer[:0], 2 * S - 3600 * S)
    with pytest.raises(InputRejected) as refused:
        classification.add_observations(lost, 1 * S + 1)
    assert refused.value.reason == "stale_features" and len(classification.fusion) == 0


def test_a_frame_older_than_the_previous_is_refused_by_the_feature_and_classification_stages() -> None:
    features, classification = colour_stages()
    image = np.zeros((480, 640, 3), np.uint8)
    view = np.full(5, 100.0, np.float32)
    buffer = coloured_buffer(np.arange(5, dtype=np.uint32), view, view, np.full((5, 3), 120, np.uint8))
    observed = features.process(buffer, image, 10 * S)
    classification.classify(observed, buffer, 10 * S)
    late = 10 * S - S // 10  # 0.1 s back: disorder, not a clock jump
    with pytest.raises(InputRejected) as refused:
        features.process(buffer, image, late)
    assert refused.value.reason == "out_of_order"
    with pytest.raises(InputRejected) as refused:
        classification.classify(observed, buffer, late)
    assert refused.value.reason == "out_of_order" and len(classification.fusion) == 5


def test_a_feature_cloud_without_point_ids_is_classified_on_its_own() -> None:
    feature_stage, classification = colour_stages()
    view = np.full(4, 100.0, np.float32)
    buffer = coloured_buffer(np.arange(4, dtype=np.uint32), view, view, np.tile([[40, 200, 40]], (4, 1)).astype(np.uint8))
    from weedseg_ros.core.cloud import drop_fields

    plain = drop_fields(buffer, ["point_id"])
    features = feature_stage.process(plain, None, 1 * S)
    assert features.size == 4
    classified, labels = classification.classify(features, plain, 1 * S)
    assert labels.tolist() == [CROP] * 4 and "n_obs" not in classified.dtype.names


def test_seen_points_keep_what_an_earlier_image_saw_while_it_is_in_the_buffer() -> None:
    from weedseg_ros.core.point_state import SeenPoints

    seen = SeenPoints()
    assert seen.update(ids(1, 2, 3), np.array([True, False, False])).tolist() == [True, False, False]
    assert seen.update(ids(1, 2, 3, 4), np.array([False, True, False, False])).tolist() == [True, True, False, False]
    assert seen.update(ids(2, 3), np.array([False, False])).tolist() == [True, False]  # 1 left the buffer
    assert len(seen) == 1
    assert seen.update(ids(1, 2), np.array([False, False])).tolist() == [False, True]  # 1 is forgotten
    seen.reset()
    assert not seen.update(ids(2), np.array([False])).any()
    with pytest.raises(PointCloudFormatError):
        seen.update(ids(1, 2), np.array([True]))


def test_keep_features_puts_this_frames_observations_on_their_buffer_rows() -> None:
    extractor = FeatureExtractor(FeatureConfig(groups=("colour",), normalisation="none"))
    features = FeatureStage(extractor)
    classification = ClassificationStage(colour_model(), ClassificationConfig(keep_features=True),
                                         SmoothingConfig(component_radius=0.0))
    u = np.full(6, 100.0, np.float32)
    u[:3] = np.nan  # points 5, 4, 3 are not in this image
    buffer = coloured_buffer(np.array([5, 4, 3, 2, 1, 0], np.uint32), u, np.full(6, 100.0, np.float32),
                             np.tile([[40, 200, 40]], (6, 1)).astype(np.uint8))
    observed = features.process(buffer, None, 1 * S)
    classified, _ = classification.classify(observed, buffer, 1 * S)
    exg = classified["f_colour_exg"]
    assert np.all(np.isnan(exg[:3])) and np.all(np.isfinite(exg[3:]))
    order = np.argsort(observed["point_id"])
    np.testing.assert_array_equal(exg[3:][::-1], observed["f_colour_exg"][order])
