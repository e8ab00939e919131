"""classifier node with real rclpy: feature cloud -> classified cloud + overlay; start-up refusals."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2

from test_node_harness import Harness
from weedseg_ros.core.classifier import KMeansClassifier
from weedseg_ros.core.labels import CLASS_COLOURS, CROP, SOIL, WEED
from weedseg_ros.core.model_file import TrainedModel, save_model
from weedseg_ros.errors import ConfigError, ModelFileError
from weedseg_ros.msgs.image import array_to_image, image_to_rgb
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array, unpack_rgb
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.classifier import ClassifierNode

T0 = 1_700_000_000_000_000_000
FEATURES = ["f_colour_r", "f_colour_g", "f_colour_b", "f_colour_exg", "f_colour_tgi", "f_colour_vari"]
REPO = Path(__file__).resolve().parents[1]
# Feature vectors of pure soil-brown, crop-green and weed-red points (values only need to be distinct).
CENTRES = np.array([[0.5, 0.3, 0.2, -0.1, 0.0, 0.0], [0.1, 0.8, 0.1, 1.4, 0.5, 1.0], [0.8, 0.1, 0.1, -0.6, -0.2, -1.0]])


@pytest.fixture()
def model_path(tmp_path):
    model = TrainedModel(KMeansClassifier(CENTRES, np.array([SOIL, CROP, WEED])), tuple(FEATURES))
    return str(save_model(tmp_path / "model.npz", model))


def overrides(model_path: str, *extra: Parameter) -> list[Parameter]:
    return [Parameter("model_path", value=model_path), *extra]


def feature_cloud(stamp_ns: int) -> PointCloud2:
    """Three points, one per class, with pixel coordinates, a ground-truth field and feature fields."""
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4"), ("u", "<f4"), ("v", "<f4"), ("visible", "u1"), ("gt_label", "u1")]
    fields += [(name, "<f4") for name in FEATURES]
    cloud = np.zeros(3, dtype=fields)
    cloud["x"] = [1.0, 2.0, 3.0]
    cloud["rgb"] = np.array([0x111111, 0x222222, 0x333333], np.uint32).view(np.float32)
    cloud["u"] = [4.0, 10.0, 16.0]
    cloud["v"] = [4.0, 4.0, 4.0]
    cloud["visible"] = 1
    cloud["gt_label"] = [SOIL, CROP, WEED]
    for i, name in enumerate(FEATURES):
        cloud[name] = CENTRES[:, i]
    return array_to_cloud(cloud, "odom", stamp_ns)


def rgb_of(code: int) -> list[int]:
    return unpack_rgb(np.array([CLASS_COLOURS[code]], np.uint32))[0].tolist()


def test_classifies_and_draws_overlay(context, model_path):
    best_effort = ClassifierNode(context=context, parameter_overrides=[*overrides(model_path),
                                                                       Parameter("qos.output_reliability", value="best_effort")])
    assert best_effort.pub_classified.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT  # overridable
    best_effort.destroy_node()
    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path))
    assert node.pub_classified.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    harness = Harness(context, node)
    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        overlay = harness.collect("/weedseg/overlay", Image)
        harness.publish("/weedseg/features", feature_cloud(T0))
        assert harness.spin_until(lambda: classified)
        msg = classified[0]
        assert msg.header.frame_id == "odom" and msg.header.stamp == ns_to_stamp(T0)
        cloud = cloud_to_array(msg)
        assert cloud.dtype["label"] == np.uint8 and cloud.dtype["confidence"] == np.float32
        assert list(cloud["label"]) == [SOIL, CROP, WEED]
        assert np.all((cloud["confidence"] > 0.5) & (cloud["confidence"] <= 1.0))
        assert list(cloud["gt_label"]) == [SOIL, CROP, WEED]  # pass-through
        assert not set(FEATURES) & set(cloud.dtype.names)  # features dropped by default
        assert unpack_rgb(cloud["rgb"]).tolist() == [rgb_of(SOIL), rgb_of(CROP), rgb_of(WEED)]

        pixels = np.full((12, 24, 3), 40, np.uint8)
        harness.publish("/weedseg/coloured/image", array_to_image(pixels, "bgr8", "camera_optical", T0))
        assert harness.spin_until(lambda: overlay)
        drawn = image_to_rgb(overlay[0])
        assert overlay[0].header.stamp == ns_to_stamp(T0) and overlay[0].header.frame_id == "camera_optical"
        assert drawn[4, 10].tolist() == rgb_of(CROP) and drawn[4, 16].tolist() == rgb_of(WEED)
        assert drawn[4, 4].tolist() == rgb_of(SOIL) and drawn[10, 20].tolist() == [40, 40, 40]

        # A feature cloud lacking the model's features is dropped; the next good one is classified.
        bare = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        harness.publish("/weedseg/features", array_to_cloud(bare, "odom", T0 + 1000))
        assert harness.spin_until(lambda: node.diagnostics.drops_total.get("missing_features") == 1)
        harness.publish("/weedseg/features", feature_cloud(T0 + 2000))
        assert harness.spin_until(lambda: len(classified) == 2)

        # A frame with no visible point (e.g. the lidar saw nothing in the camera's view) gets a plain overlay.
        hidden = cloud_to_array(feature_cloud(T0 + 3000))
        hidden["visible"] = 0
        harness.publish("/weedseg/features", array_to_cloud(hidden, "odom", T0 + 3000))
        harness.publish("/weedseg/coloured/image", array_to_image(pixels, "bgr8", "camera_optical", T0 + 3000))
        assert harness.spin_until(lambda: len(overlay) == 2)
        assert np.all(image_to_rgb(overlay[1]) == 40)
        # The cloud of T0 + 2000 never got its image: a lost overlay, a drop.
        assert node.diagnostics.drops_total.get("overlay_unpaired") == 1
        # An image whose frame the feature extractor skipped is unused by design: counted, no drop, no WARN.
        harness.publish("/weedseg/coloured/image", array_to_image(pixels, "bgr8", "camera_optical", T0 + 4000))
        harness.publish("/weedseg/coloured/image", array_to_image(pixels, "bgr8", "camera_optical", T0 + 5000))
        harness.publish("/weedseg/features", feature_cloud(T0 + 5000))
        assert harness.spin_until(lambda: len(overlay) == 3)
        assert node.diagnostics.unmatched_total.get("overlay_image_unused") == 1
        assert node.diagnostics.drops_total.get("overlay_unpaired") == 1
        assert "internal_error" not in node.diagnostics.drops_total
    finally:
        harness.close()


def test_original_colour_and_kept_features(context, model_path):
    node = ClassifierNode(
        context=context,
        parameter_overrides=overrides(model_path, Parameter("colour_mode", value="original"), Parameter("keep_features", value=True),
                                      Parameter("publish_overlay", value=False)),
    )
    harness = Harness(context, node)
    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        harness.publish("/weedseg/features", feature_cloud(T0))
        assert harness.spin_until(lambda: classified)
        cloud = cloud_to_array(classified[0])
        assert cloud["rgb"].view(np.uint32).tolist() == [0x111111, 0x222222, 0x333333]
        assert set(FEATURES) <= set(cloud.dtype.names)
        # An input 'rgb' held as UINT32 (0xAARRGGBB) comes out as RViz FLOAT32 bits, not as a converted value.
        words = cloud_to_array(feature_cloud(T0 + 1))
        words = words.astype([(n, "<u4" if n == "rgb" else words.dtype[n]) for n in words.dtype.names])
        words["rgb"] = [0xFF804020, 0x20C020, 0xC02020]
        harness.publish("/weedseg/features", array_to_cloud(words, "odom", T0 + 100))
        assert harness.spin_until(lambda: len(classified) == 2)
        cloud = cloud_to_array(classified[1])
        assert cloud.dtype["rgb"] == np.float32
        assert cloud["rgb"].view(np.uint32).tolist() == [0x804020, 0x20C020, 0xC02020]
    finally:
        harness.close()


def test_start_up_refusals(context, model_path, tmp_path):
    with pytest.raises(ConfigError, match="parameter 'model_path'"):
        ClassifierNode(context=context, parameter_overrides=[Parameter("groups", value=["colour"])])
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(Path(model_path).read_bytes()[:200])
    with pytest.raises(ModelFileError):
        ClassifierNode(context=context, parameter_overrides=overrides(str(corrupt)))
    # feature settings are the model's: given ones (for the training tools) are neither declared nor typos
    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path, Parameter("groups", value=["range"])))
    try:
        assert not node.has_parameter("groups") and node.unknown_parameters() == []
    finally:
        node.destroy_node()


def test_console_script_exits_non_zero_on_a_bad_model(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    missing = tmp_path / "missing.npz"
    result = subprocess.run(
        [sys.executable, "-m", "weedseg_ros.nodes.classifier", "--ros-args", "-p", f"model_path:={missing}"],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 1
    assert "start-up failed" in result.stderr and str(missing) in result.stderr


def test_features_announced_with_other_parameters_are_refused_until_they_match(context, model_path):
    import json

    from std_msgs.msg import String

    from weedseg_ros.core.features import FeatureConfig, FeatureExtractor
    from weedseg_ros.core.model_file import feature_fingerprint
    from weedseg_ros.graph import topic
    from weedseg_ros.nodes.node import latched_qos

    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path, Parameter("publish_overlay", value=False)))
    harness = Harness(context, node)
    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        announce = harness.publisher(topic("feature_description"), String, latched_qos())
        config = FeatureConfig(groups=("colour",))
        names = FeatureExtractor(config).feature_names
        wider = FeatureConfig(groups=("range", "colour"))  # an extractor configured with other groups
        announce.publish(String(data=json.dumps(feature_fingerprint(FeatureExtractor(wider).feature_names, wider, None))))
        assert harness.spin_until(lambda: node.feature_mismatch is not None)
        harness.publish("/weedseg/features", feature_cloud(T0))
        assert harness.spin_until(lambda: node.diagnostics.drops_total.get("feature_mismatch") == 1)
        assert classified == []
        announce.publish(String(data=json.dumps(feature_fingerprint(names, config, None))))
        assert harness.spin_until(lambda: node.feature_mismatch is None)
        harness.publish("/weedseg/features", feature_cloud(T0 + 1000))
        assert harness.spin_until(lambda: len(classified) == 1)
    finally:
        harness.close()


@pytest.mark.parametrize("radius", [0, 2])
def test_overlay_radius_is_the_half_width_of_the_square_drawn_per_point(context, model_path, radius):
    """``overlay_radius`` r: each visible point is a (2r+1) x (2r+1) square centred on its rounded pixel; at the
    image border the square is cut off (not wrapped round to the other side)."""
    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path, Parameter("overlay_radius", value=radius)))
    harness = Harness(context, node)
    try:
        overlay = harness.collect("/weedseg/overlay", Image)
        cloud = cloud_to_array(feature_cloud(T0))
        # soil at (0.4, 0.4) -> pixel (0, 0), the top left corner; crop at (10.4, 3.6) -> (10, 4), inside;
        # weed at (23.4, 11.4) -> (23, 11), the bottom right corner of the 24 x 12 image
        cloud["u"] = [0.4, 10.4, 23.4]
        cloud["v"] = [0.4, 3.6, 11.4]
        harness.publish("/weedseg/features", array_to_cloud(cloud, "odom", T0))
        pixels = np.full((12, 24, 3), 40, np.uint8)
        harness.publish("/weedseg/coloured/image", array_to_image(pixels, "rgb8", "camera_optical", T0))
        assert harness.spin_until(lambda: overlay)
        drawn = image_to_rgb(overlay[0])
        expected = np.full((12, 24, 3), 40, np.uint8)
        for (col, row), code in zip([(0, 0), (10, 4), (23, 11)], [SOIL, CROP, WEED]):
            expected[max(row - radius, 0):row + radius + 1, max(col - radius, 0):col + radius + 1] = rgb_of(code)
        np.testing.assert_array_equal(drawn, expected)
        # The extents, spelled out: the crop square spans rows 4-r .. 4+r and columns 10-r .. 10+r.
        crop = np.all(drawn == rgb_of(CROP), axis=2)
        rows, cols = np.nonzero(crop)
        assert (rows.min(), rows.max(), cols.min(), cols.max()) == (4 - radius, 4 + radius, 10 - radius, 10 + radius)
        assert crop.sum() == (2 * radius + 1) ** 2
        for code, corner in ((SOIL, (slice(0, radius + 1), slice(0, radius + 1))),
                             (WEED, (slice(11 - radius, 12), slice(23 - radius, 24)))):
            mask = np.all(drawn == rgb_of(code), axis=2)
            assert mask.sum() == (radius + 1) ** 2 and mask[corner].all()  # the corner quarter only: nothing wrapped
    finally:
        harness.close()


def test_observations_are_fused_into_the_coloured_buffer_which_is_what_is_published(context, model_path):
    """Feature clouds with point ids (the observed points) pair with the frame's coloured buffer: every buffer
    point is published with its fused label and n_obs, a point keeps its label in the frames after it was
    observed, and a point never observed is UNKNOWN."""
    from weedseg_ros.core.labels import UNKNOWN

    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path, Parameter("publish_overlay", value=False),
                                                                         Parameter("smoothing.component_radius", value=0.0)))
    harness = Harness(context, node)

    def with_ids(cloud: np.ndarray, ids: list[int]) -> np.ndarray:
        from weedseg_ros.core.cloud import with_fields

        return with_fields(cloud, {"point_id": np.array(ids, np.uint32)})

    features = cloud_to_array(feature_cloud(T0))
    buffer = np.array(features[[name for name in features.dtype.names if not name.startswith("f_")]], copy=True)
    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        # frame 1: the buffer holds points 10, 11, 12 and 13; the image observed 10, 11 and 12
        buffer1 = np.concatenate([with_ids(buffer, [10, 11, 12]), with_ids(buffer[:1], [13])])
        harness.publish("/weedseg/coloured", array_to_cloud(buffer1, "odom", T0))
        harness.publish("/weedseg/features", array_to_cloud(with_ids(features, [10, 11, 12]), "odom", T0))
        assert harness.spin_until(lambda: len(classified) == 1)
        first = cloud_to_array(classified[0])
        assert first["point_id"].tolist() == [10, 11, 12, 13]
        assert first["label"].tolist() == [SOIL, CROP, WEED, UNKNOWN] and first["n_obs"].tolist() == [1, 1, 1, 0]
        # frame 2: nothing new observed; 10 left the buffer; 11..13 keep what they had
        harness.publish("/weedseg/features", array_to_cloud(with_ids(features[:0], []), "odom", T0 + 100_000_000))
        harness.publish("/weedseg/coloured", array_to_cloud(buffer1[1:], "odom", T0 + 100_000_000))
        assert harness.spin_until(lambda: len(classified) == 2)
        second = cloud_to_array(classified[1])
        assert second["point_id"].tolist() == [11, 12, 13] and second["label"].tolist() == [CROP, WEED, UNKNOWN]
        assert not any(name.startswith("f_") for name in second.dtype.names)
    finally:
        harness.close()


def test_the_overlay_is_drawn_only_while_someone_watches_it(context, model_path):
    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path))
    harness = Harness(context, node)
    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        harness.publish("/weedseg/features", feature_cloud(T0))
        assert harness.spin_until(lambda: classified)
        assert len(node.pairs) == 0  # nobody subscribes /weedseg/overlay: the classified cloud waits for no image
        for k in range(3):  # ... and no image is held for it
            harness.publish("/weedseg/coloured/image", array_to_image(np.full((12, 24, 3), 40, np.uint8), "bgr8",
                                                                      "camera_optical", T0 + 100 + k))
        assert harness.spin_until(lambda: sum(n for topic, n in node.diagnostics.received_total.items() if topic.endswith("coloured/image")) >= 3)
        assert len(node.pairs) == 0
        overlay = harness.collect("/weedseg/overlay", Image)
        assert harness.spin_until(lambda: node.pub_overlay.get_subscription_count() > 0)
        harness.publish("/weedseg/features", feature_cloud(T0 + 1000))
        harness.publish("/weedseg/coloured/image", array_to_image(np.full((12, 24, 3), 40, np.uint8), "bgr8",
                                                                  "camera_optical", T0 + 1000))
        assert harness.spin_until(lambda: overlay)
    finally:
        harness.close()


def test_features_whose_coloured_cloud_never_came_are_published_with_the_next_one(context, model_path):
    """The feature extractor observes a point once: when a frame's coloured cloud does not reach the classifier,
    its features are fused anyway (counted ``features_unpaired``), and the next classified cloud carries their
    labels instead of UNKNOWN."""
    from weedseg_ros.core.cloud import with_fields

    node = ClassifierNode(context=context, parameter_overrides=overrides(model_path, Parameter("publish_overlay", value=False),
                                                                         Parameter("smoothing.component_radius", value=0.0)))
    harness = Harness(context, node)
    features = cloud_to_array(feature_cloud(T0))
    buffer = np.array(features[[name for name in features.dtype.names if not name.startswith("f_")]], copy=True)

    def ids(cloud: np.ndarray, values: list[int]) -> np.ndarray:
        return with_fields(cloud, {"point_id": np.array(values, np.uint32)})

    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        # frame 1 observed points 10, 11, 12; its coloured cloud is lost on the way to the classifier
        harness.publish("/weedseg/features", array_to_cloud(ids(features, [10, 11, 12]), "odom", T0))
        assert harness.spin_until(lambda: len(node.buffers) == 1)
        # frame 2 observes point 13 only; its buffer holds 10..13
        buffer2 = np.concatenate([ids(buffer, [10, 11, 12]), ids(buffer[:1], [13])])
        harness.publish("/weedseg/features", array_to_cloud(ids(features[:1], [13]), "odom", T0 + 100_000_000))
        harness.publish("/weedseg/coloured", array_to_cloud(buffer2, "odom", T0 + 100_000_000))
        assert harness.spin_until(lambda: len(classified) == 1)
        out = cloud_to_array(classified[0])
        assert out["point_id"].tolist() == [10, 11, 12, 13]
        assert out["label"].tolist() == [SOIL, CROP, WEED, SOIL] and out["n_obs"].tolist() == [1, 1, 1, 1]
        assert node.diagnostics.events_total.get("features_unpaired") == 1 and not node.diagnostics.drops_total
    finally:
        harness.close()
