"""feature_extractor node with real rclpy: coloured cloud (+ same-stamp image) -> feature cloud."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, PointCloud2

from test_node_harness import Harness
from weedseg_ros.core.classifier import KMeansClassifier
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_to_dict
from weedseg_ros.core.model_file import TrainedModel, save_model
from weedseg_ros.errors import ConfigError, ModelFileError
from weedseg_ros.msgs.image import array_to_image
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array, pack_rgb
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.feature_extractor import FeatureExtractorNode

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
COLOUR_NAMES = ["f_colour_r", "f_colour_g", "f_colour_b", "f_colour_exg", "f_colour_tgi", "f_colour_vari"]


def coloured_cloud(stamp_ns: int, *, with_pixels: bool = True) -> PointCloud2:
    n = 30
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("rgb", "<f4"), ("ring", "<u2")]
    if with_pixels:
        fields += [("u", "<f4"), ("v", "<f4")]
    cloud = np.zeros(n, dtype=fields)
    grid = np.arange(n)
    cloud["x"], cloud["y"], cloud["z"] = (grid % 6) * 0.05, (grid // 6) * 0.05, 0.01 * (grid % 3)
    cloud["intensity"] = grid
    colours = np.zeros((n, 3), np.uint8)
    colours[:, 1] = 200
    colours[::2, 0] = 150
    cloud["rgb"] = pack_rgb(colours)
    cloud["ring"] = 7
    if with_pixels:
        cloud["u"] = 5 + (grid % 6) * 8
        cloud["v"] = 5 + (grid // 6) * 8
    return array_to_cloud(cloud, "odom", stamp_ns)


def camera_image(stamp_ns: int) -> Image:
    pixels = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    return array_to_image(pixels, "rgb8", "camera_optical", stamp_ns)


def trained_on(tmp_path, *, colour_reference=None, **settings) -> str:
    """A model file trained on the features of ``FeatureConfig(**settings)`` (recorded in the file)."""
    config = FeatureConfig(**settings)
    names = FeatureExtractor(config).feature_names
    model = dataclasses.replace(kmeans_model(names), feature_config=feature_config_to_dict(config),
                                colour_reference=colour_reference)
    return str(save_model(tmp_path / f"model_{len(list(tmp_path.iterdir()))}.npz", model))


def test_range_and_colour_without_image(context, tmp_path):
    node = FeatureExtractorNode(
        context=context,
        parameter_overrides=[Parameter("model_path", value=trained_on(tmp_path, groups=("range", "colour"),
                                                                     normalisation="none"))],
    )
    assert not node.needs_image
    harness = Harness(context, node)
    try:
        out = harness.collect("/weedseg/features", PointCloud2)
        harness.publish("/weedseg/coloured", coloured_cloud(T0))
        assert harness.spin_until(lambda: len(out) == 1)
        assert out[0].header.frame_id == "odom" and out[0].header.stamp == ns_to_stamp(T0)
        cloud = cloud_to_array(out[0])
        assert set(node.extractor.feature_names) <= set(cloud.dtype.names)
        assert {"ring", "u", "v", "rgb"} <= set(cloud.dtype.names)  # pass-through fields
        assert np.all(cloud["ring"] == 7)
        np.testing.assert_allclose(cloud["f_range_height"], cloud["z"])
        # A cloud without intensity cannot give range features: dropped, node keeps running.
        bad = np.zeros(5, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
        harness.publish("/weedseg/coloured", array_to_cloud(bad, "odom", T0 + MS))
        assert harness.spin_until(lambda: node.diagnostics.drops_total.get("malformed_cloud") == 1)
        harness.publish("/weedseg/coloured", coloured_cloud(T0 + 2 * MS))
        assert harness.spin_until(lambda: len(out) == 2)
    finally:
        harness.close()


def test_texture_pairs_cloud_and_image_by_exact_stamp(context, tmp_path):
    node = FeatureExtractorNode(
        context=context,
        parameter_overrides=[Parameter("model_path", value=trained_on(tmp_path, groups=("colour", "gray"),
                                                                     normalisation="none"))],
    )
    assert node.needs_image
    harness = Harness(context, node)
    try:
        out = harness.collect("/weedseg/features", PointCloud2)
        drops = node.diagnostics.drops_total
        harness.publish("/weedseg/coloured/image", camera_image(T0))
        harness.publish("/weedseg/coloured", coloured_cloud(T0))
        assert harness.spin_until(lambda: len(out) == 1)
        cloud = cloud_to_array(out[0])
        assert "f_gray_mean" in cloud.dtype.names and np.all(np.isfinite(cloud["f_gray_mean"]))
        # A cloud whose image never comes is evicted when a later pair completes.
        harness.publish("/weedseg/coloured", coloured_cloud(T0 + 100 * MS))
        assert harness.spin_until(lambda: len(node.pairs) == 1)
        harness.publish("/weedseg/coloured", coloured_cloud(T0 + 200 * MS))
        assert harness.spin_until(lambda: len(node.pairs) == 2)
        harness.publish("/weedseg/coloured/image", camera_image(T0 + 200 * MS))
        assert harness.spin_until(lambda: len(out) == 2)
        assert out[1].header.stamp == ns_to_stamp(T0 + 200 * MS)
        assert drops.get("unpaired") == 1
        # A cloud without pixel coordinates is dropped with a reason.
        harness.publish("/weedseg/coloured/image", camera_image(T0 + 300 * MS))
        harness.publish("/weedseg/coloured", coloured_cloud(T0 + 300 * MS, with_pixels=False))
        assert harness.spin_until(lambda: drops.get("malformed_cloud") == 1), drops
    finally:
        harness.close()


def kmeans_model(feature_names: list[str]) -> TrainedModel:
    centres = np.stack([np.full(len(feature_names), 0.1), np.full(len(feature_names), 0.9)])
    return TrainedModel(KMeansClassifier(centres, np.array([0, 1])), tuple(feature_names))


def test_the_model_file_owns_the_feature_settings(context, tmp_path):
    """The features are computed with the model's settings; the node declares none of them, and given ones
    (for the training tools) change nothing."""
    path = trained_on(tmp_path, groups=("colour", "gray"), gray_window=9, normalisation="none")
    node = FeatureExtractorNode(context=context, parameter_overrides=[
        Parameter("model_path", value=path), Parameter("groups", value=["range"]), Parameter("gray_window", value=5)])
    try:
        assert node.feature_config == FeatureConfig(groups=("colour", "gray"), gray_window=9, normalisation="none")
        assert not node.has_parameter("groups") and not node.has_parameter("gray_window")
        assert node.unknown_parameters() == []  # training-only names are no typos
    finally:
        node.destroy_node()


def test_start_up_refusals(context, tmp_path):
    with pytest.raises(ConfigError, match="parameter 'model_path'"):
        FeatureExtractorNode(context=context)
    unrecorded = save_model(tmp_path / "unrecorded.npz", kmeans_model(COLOUR_NAMES))  # no feature settings
    with pytest.raises(ModelFileError, match="records no feature settings"):
        FeatureExtractorNode(context=context, parameter_overrides=[Parameter("model_path", value=str(unrecorded))])
    wrong = dataclasses.replace(kmeans_model(COLOUR_NAMES[:3]), feature_config={"groups": ["colour"]})
    with pytest.raises(ModelFileError, match="do not match the model"):
        FeatureExtractorNode(context=context, parameter_overrides=[
            Parameter("model_path", value=str(save_model(tmp_path / "wrong.npz", wrong)))])


@pytest.mark.parametrize("newest_only, expected", [(True, [4]), (False, [0, 1, 2, 3, 4])])
def test_a_busy_extractor_skips_to_the_newest_cloud_and_counts_the_skipped(context, tmp_path, newest_only, expected):
    """``qos.newest_only`` (default) lets a feature extractor that fell behind skip to the newest cloud (no
    growing latency), each skipped cloud counted as ``skipped_while_busy``; off, it works off its queue."""
    node = FeatureExtractorNode(
        context=context,
        parameter_overrides=[Parameter("model_path", value=trained_on(tmp_path, groups=("range", "colour"),
                                                                     normalisation="none")),
                             Parameter("qos.newest_only", value=newest_only)],
    )
    harness = Harness(context, node)
    try:
        out = harness.collect("/weedseg/features", PointCloud2)
        publisher = harness.publisher("/weedseg/coloured", PointCloud2)
        publisher.publish(coloured_cloud(T0 - MS))  # the first message: the sequence starts
        assert harness.spin_until(lambda: len(out) == 1)
        out.clear()
        for k in range(5):  # a burst while the node is busy (not spinning)
            publisher.publish(coloured_cloud(T0 + k * MS))
        time.sleep(0.5)
        assert harness.spin_until(lambda: len(out) == len(expected))
        harness.spin_for(0.3)
        assert [(s.sec * 1_000_000_000 + s.nanosec - T0) // MS for s in (m.header.stamp for m in out)] == expected
        assert node.diagnostics.drops_total.get("skipped_while_busy", 0) == 5 - len(expected)
    finally:
        harness.close()


def test_the_feature_description_is_latched_for_late_subscribers(context, tmp_path):
    import json

    from std_msgs.msg import String

    from weedseg_ros.core.model_file import feature_fingerprint
    from weedseg_ros.graph import topic
    from weedseg_ros.nodes.node import latched_qos

    reference = np.full((3, 256), 1.0 / 256)
    node = FeatureExtractorNode(context=context, parameter_overrides=[
        Parameter("model_path", value=trained_on(tmp_path, groups=("range", "colour"), colour_reference=reference))])
    harness = Harness(context, node)
    try:
        described = harness.collect(topic("feature_description"), String, latched_qos())  # subscribes after the publish
        assert harness.spin_until(lambda: len(described) == 1)
        assert json.loads(described[0].data) == json.loads(json.dumps(
            feature_fingerprint(node.extractor.feature_names, node.feature_config, reference)))
    finally:
        harness.close()
