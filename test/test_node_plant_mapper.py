"""plant_mapper node with real rclpy: classified clouds -> plants, weed targets, markers, map; drops; offline == node."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from test_node_harness import Harness
from test_plant_map import cloud, disc
from weedseg_ros.core.labels import CROP, SOIL, WEED
from weedseg_ros.core.plant_map import PlantMap, PlantMapConfig, plants_cloud
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.nodes.plant_mapper import PlantMapperNode
from weedseg_ros.tools.runner import GraphParameters, OfflineGraph

T0 = 1_700_000_000_000_000_000
S = 1_000_000_000
PARAMS = [Parameter("voxel_size", value=0.01), Parameter("link_distance", value=0.02), Parameter("map_period", value=0.1),
          Parameter("update_period", value=0.0), Parameter("confirm_updates", value=1)]


def scene(k: int) -> np.ndarray:
    """A crop plant, a weed 40 cm away and a weed touching the crop, over soil; shifted a little per frame."""
    crop, weed, near = disc(0.0, 0.0, 0.06), disc(0.4, 0.1, 0.02), disc(0.08, 0.0, 0.015)
    soil = disc(0.2, -0.2, 0.05)
    pts = np.vstack([crop, weed, near, soil]) + [0.0, 0.0, 0.001 * k]
    labels = np.r_[np.full(len(crop), CROP), np.full(len(weed), WEED), np.full(len(near), WEED), np.full(len(soil), SOIL)]
    return cloud(pts, labels, 0.8, rgb=np.full(len(pts), 0x204060, np.uint32).view(np.float32))


def test_publishes_plants_targets_markers_and_map_equal_to_the_core(context):
    node = PlantMapperNode(context=context, parameter_overrides=PARAMS)
    harness = Harness(context, node)
    try:
        plants_msgs = harness.collect("/weedseg/plants", PointCloud2)
        targets = harness.collect("/weedseg/weed_targets", PoseArray)
        markers = harness.collect("/weedseg/plants/markers", MarkerArray)
        maps = harness.collect("/weedseg/map", PointCloud2)
        core = PlantMap(PlantMapConfig(voxel_size=0.01, link_distance=0.02, update_period=0.0, confirm_updates=1))
        for k in range(3):
            harness.publish("/weedseg/classified", array_to_cloud(scene(k), "odom", T0 + k * S // 10))
            expected = core.update(scene(k), T0 + k * S // 10)
            assert harness.spin_until(lambda: len(plants_msgs) > k and len(targets) > k)
            got = cloud_to_array(plants_msgs[k])
            assert np.array_equal(got, plants_cloud(expected))  # the node publishes the core's plants, bit for bit
        assert harness.spin_until(lambda: maps and maps[-1].header.stamp.nanosec == (T0 + 2 * S // 10) % S)  # the newest
        assert np.array_equal(cloud_to_array(maps[-1]), core.voxels())
        assert maps[-1].header.frame_id == "odom"
        plants = cloud_to_array(plants_msgs[-1])
        assert sorted(plants["label"].tolist()) == [CROP, WEED]  # the touching weed is part of the crop plant
        weed = plants[plants["label"] == WEED][0]
        assert weed["treatable"] == 1 and weed["id"] == cloud_to_array(plants_msgs[0])["id"][plants["label"] == WEED][0]
        assert len(targets[-1].poses) == 1 and targets[-1].header.frame_id == "odom"
        assert targets[-1].poses[0].position.x == pytest.approx(float(weed["x"]))
        assert harness.spin_until(lambda: len(markers) >= 3)
        kinds = [m.type for m in markers[-1].markers]
        assert markers[-1].markers[0].action == Marker.DELETEALL and kinds.count(Marker.CYLINDER) == 2 and kinds.count(Marker.TEXT_VIEW_FACING) == 2
        assert node.diagnostics.drops_total == {}
    finally:
        harness.close()


def test_malformed_clouds_are_counted_drops_and_the_node_keeps_running(context):
    node = PlantMapperNode(context=context, parameter_overrides=PARAMS)
    harness = Harness(context, node)
    try:
        plants_msgs = harness.collect("/weedseg/plants", PointCloud2)
        no_label = np.zeros(3, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("confidence", "<f4")])
        harness.deliver(node, "/weedseg/classified", array_to_cloud(no_label, "odom", T0))
        harness.deliver(node, "/weedseg/classified", array_to_cloud(scene(0), "base_link", T0))
        harness.deliver(node, "/weedseg/classified", array_to_cloud(scene(0), "odom", T0 + S))
        harness.deliver(node, "/weedseg/classified", array_to_cloud(scene(1), "odom", T0 + S))  # same stamp
        zero = array_to_cloud(scene(0), "odom", T0)
        zero.header.stamp.sec = zero.header.stamp.nanosec = 0
        harness.deliver(node, "/weedseg/classified", zero)
        assert harness.spin_until(lambda: len(plants_msgs) == 1)
        drops = node.diagnostics.drops_total
        assert drops == {"malformed_cloud": 1, "wrong_frame": 1, "out_of_order": 1, "bad_stamp": 1}, drops
    finally:
        harness.close()


def test_offline_runner_builds_the_nodes_plant_map_from_the_same_parameter_file(context, tmp_path):
    params = tmp_path / "robot.yaml"
    params.write_text(yaml.safe_dump({"/**/plant_mapper": {"ros__parameters": {
        "voxel_size": 0.02, "crop_protection_radius": 0.08, "min_plant_voxels": 5}}}))
    node = PlantMapperNode(context=context, cli_args=["--ros-args", "--params-file", str(params)])
    try:
        graph = OfflineGraph(GraphParameters.from_files([params]), extract_features=False)
        assert graph.plant_map.config == node.plant_map.config == PlantMapConfig(
            voxel_size=0.02, crop_protection_radius=0.08, min_plant_voxels=5)
    finally:
        node.destroy_node()


def test_the_example_listener_reads_the_plants_cloud():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "weed_target_listener.py"
    spec = importlib.util.spec_from_file_location("weed_target_listener", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    m = PlantMap(PlantMapConfig(voxel_size=0.01, link_distance=0.02, confirm_updates=1))
    m.update(scene(0), T0)
    rows = module.plants_array(array_to_cloud(plants_cloud(m.plants), "odom", T0))
    assert rows.size == 2 and np.array_equal(rows["id"], m.plants["id"])
    assert rows["treatable"].tolist() == m.plants["treatable"].tolist() and rows["x"].tolist() == plants_cloud(m.plants)["x"].tolist()
