"""pose_corrector node with real rclpy: cloud/scan in -> levelled cloud + ground pose out; bad input survives."""

from __future__ import annotations

import array
import contextlib
import math
import time

import numpy as np
import numpy.lib.recfunctions  # noqa: F401  (drop_fields)
import pytest
import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu, LaserScan, PointCloud2

from test_node_harness import Harness
from weedseg_ros import graph
from weedseg_ros.core.transforms import rotation_from_rpy, rotation_to_quaternion, rpy_from_rotation
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.geometry import pose_to_matrix
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode

LIDAR_HEIGHT = 0.6  # lidar above base_link
BASE_HEIGHT = 0.3  # base_link above the ground (the nominal height)
T0 = 1_700_000_000_000_000_000


def ground_cloud(n: int = 2000, seed: int = 0) -> np.ndarray:
    """A flat ground seen by a level lidar 0.9 m above it, with intensity and ring fields."""
    rng = np.random.default_rng(seed)
    cloud = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2")])
    cloud["x"] = rng.uniform(1.0, 6.0, n)
    cloud["y"] = rng.uniform(-2.0, 2.0, n)
    cloud["z"] = -(LIDAR_HEIGHT + BASE_HEIGHT) + rng.normal(0.0, 0.005, n)
    cloud["intensity"] = rng.uniform(0, 100, n)
    cloud["ring"] = np.arange(n) % 16
    return cloud


def make_node(context, *extra):
    overrides = [
        Parameter("lidar_to_base", value=[0.0, 0.0, LIDAR_HEIGHT, 0.0, 0.0, 0.0]),
        Parameter("nominal_height", value=BASE_HEIGHT),
        Parameter("diagnostics.period", value=0.2),
        *extra,
    ]
    return PoseCorrectorNode(context=context, parameter_overrides=overrides)


def test_cloud_in_levelled_and_ground_out_and_bad_input_survived(context):
    node = make_node(context)
    harness = Harness(context, node)
    try:
        levelled = harness.collect("/weedseg/levelled", PointCloud2)
        ground = harness.collect("/weedseg/ground", PoseStamped)
        diagnostics = harness.collect("/diagnostics", DiagnosticArray)

        harness.deliver(node, "/lidar/points", array_to_cloud(ground_cloud(), "velodyne", T0))
        assert harness.spin_until(lambda: levelled and ground)
        out = cloud_to_array(levelled[0])
        assert levelled[0].header.frame_id == "base_footprint"
        assert levelled[0].header.stamp == ns_to_stamp(T0)
        assert set(out.dtype.names) >= {"x", "y", "z", "intensity", "ring"}
        assert abs(float(np.median(out["z"]))) < 0.02
        assert ground[0].header.frame_id == "base_footprint"
        T = pose_to_matrix(ground[0].pose)
        assert T[2, 3] == pytest.approx(BASE_HEIGHT, abs=0.02)

        # Malformed: data shorter than width * point_step.
        bad = array_to_cloud(ground_cloud(seed=1), "velodyne", T0 + 100_000_000)
        bad.data = array.array("B", bytes(bad.data)[:-7])
        harness.deliver(node, "/lidar/points", bad)
        # Zero stamp.
        zero = array_to_cloud(ground_cloud(seed=2), "velodyne", T0)
        zero.header.stamp.sec, zero.header.stamp.nanosec = 0, 0
        harness.deliver(node, "/lidar/points", zero)
        # No z field.
        no_z = np.zeros(10, dtype=[("x", "<f4"), ("y", "<f4")])
        harness.deliver(node, "/lidar/points", array_to_cloud(no_z, "velodyne", T0 + 200_000_000))
        # Two values per point in y (PointField count 2).
        pairs = np.zeros(10, dtype=[("x", "<f4"), ("y", "<f4", (2,)), ("z", "<f4")])
        harness.deliver(node, "/lidar/points", array_to_cloud(pairs, "velodyne", T0 + 250_000_000))
        # Out of order (older than the first scan).
        harness.deliver(node, "/lidar/points", array_to_cloud(ground_cloud(seed=3), "velodyne", T0 - 1000))
        drops = node.diagnostics.drops_total
        assert harness.spin_until(lambda: sum(drops.values()) >= 5), drops
        assert drops.get("malformed_cloud") == 3 and "internal_error" not in drops, drops
        assert drops.get("bad_stamp") == 1
        assert drops.get("out_of_order") == 1

        # Good data afterwards is still processed.
        harness.deliver(node, "/lidar/points", array_to_cloud(ground_cloud(seed=4), "velodyne", T0 + 300_000_000))
        assert harness.spin_until(lambda: len(levelled) == 2)
        assert levelled[1].header.stamp == ns_to_stamp(T0 + 300_000_000)

        def has_drop_status():
            for array_msg in diagnostics:
                for status in array_msg.status:
                    if status.name.endswith("/pose_corrector"):
                        values = {kv.key: kv.value for kv in status.values}
                        if values.get("drops malformed_cloud") == "3":
                            return True
            return False

        assert harness.spin_until(has_drop_status)
    finally:
        harness.close()


def line_scan(stamp_ns: int, pitch: float) -> LaserScan:
    """A line scanner pitched down by ``pitch`` seeing flat ground (lidar at LIDAR_HEIGHT on base_link)."""
    angles = np.linspace(-0.6, 0.6, 241)
    height = LIDAR_HEIGHT + BASE_HEIGHT
    ranges = height / (np.cos(angles) * math.sin(pitch))
    msg = LaserScan()
    msg.header.frame_id = "laser"
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.angle_min, msg.angle_max = float(angles[0]), float(angles[-1])
    msg.angle_increment = float(angles[1] - angles[0])
    msg.range_min, msg.range_max = 0.1, 30.0
    msg.ranges = array.array("f", ranges.astype(np.float32).tobytes())
    return msg


def test_line_scan_mode(context):
    pitch = 0.6
    node = make_node(
        context,
        Parameter("sensor", value="linescan"),
        Parameter("lidar_to_base", value=[0.0, 0.0, LIDAR_HEIGHT, 0.0, pitch, 0.0]),
        Parameter("min_inliers", value=20),
    )
    harness = Harness(context, node)
    try:
        levelled = harness.collect("/weedseg/levelled", PointCloud2)
        for i in range(3):
            harness.deliver(node, "/scan", line_scan(T0 + i * 50_000_000, pitch))
        assert harness.spin_until(lambda: len(levelled) == 3)
        out = cloud_to_array(levelled[-1])
        assert out.size == 241
        assert float(np.max(np.abs(out["z"]))) < 0.02
        # A malformed scan (zero angle increment) is dropped, the node keeps running.
        bad = line_scan(T0 + 200_000_000, pitch)
        bad.angle_increment = 0.0
        harness.deliver(node, "/scan", bad)
        assert harness.spin_until(lambda: node.diagnostics.drops_total.get("malformed_scan") == 1)
        harness.deliver(node, "/scan", line_scan(T0 + 300_000_000, pitch))
        assert harness.spin_until(lambda: len(levelled) == 4)
    finally:
        harness.close()


def _imu(frame: str, stamp_ns: int, R_ref_imu: np.ndarray) -> Imu:
    msg = Imu()
    msg.header.frame_id = frame
    msg.header.stamp = ns_to_stamp(stamp_ns)
    x, y, z, w = rotation_to_quaternion(R_ref_imu)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = float(x), float(y), float(z), float(w)
    return msg


def test_imu_input(context):
    # The IMU is mounted turned 90 deg about z (its x axis along base_link's y): base_link's pitch is its roll.
    node = make_node(context, Parameter("imu_mode", value="replace"), Parameter("imu_frame", value="imu"),
                     Parameter("imu_to_base", value=[0.0, 0.0, math.pi / 2]))
    harness = Harness(context, node)
    try:
        ground = harness.collect("/weedseg/ground", PoseStamped)
        pitch = 0.05
        R_ref_imu = rotation_from_rpy(0.0, pitch, 0.0) @ rotation_from_rpy(0.0, 0.0, math.pi / 2)
        harness.deliver(node, "/imu", _imu("imu", T0, R_ref_imu))
        no_orientation = _imu("imu", T0 + 1, np.eye(3))
        no_orientation.orientation_covariance[0] = -1.0
        harness.deliver(node, "/imu", no_orientation)
        harness.deliver(node, "/imu", _imu("base_link", T0 + 2, np.eye(3)))  # not the configured IMU frame
        harness.deliver(node, "/imu", _imu("imu", T0 - 5_000_000, np.eye(3)))  # 5 ms back: out of order
        drops = node.diagnostics.drops_total
        assert harness.spin_until(lambda: sum(drops.values()) == 3), drops
        assert drops == {"bad_transform": 1, "wrong_frame": 1, "out_of_order": 1}, drops
        harness.deliver(node, "/lidar/points", array_to_cloud(ground_cloud(), "velodyne", T0 + 1000))
        assert harness.spin_until(lambda: ground)
        roll_out, pitch_out, _ = rpy_from_rotation(pose_to_matrix(ground[0].pose)[:3, :3])
        assert roll_out == pytest.approx(0.0, abs=1e-6) and pitch_out == pytest.approx(pitch, abs=1e-6)
    finally:
        harness.close()


def _organized_sweep(seed: int) -> np.ndarray:
    """A noisy organized VLP-16-like sweep (firings x 16 rings) of the flat ground; upward beams: no return."""
    firings = 900
    azimuth = np.radians(np.arange(firings) * 360.0 / firings)
    elevation = np.radians(np.linspace(-15.0, 15.0, 16))
    down = -np.sin(elevation)
    ranges = np.where(down > 0, (LIDAR_HEIGHT + BASE_HEIGHT) / np.where(down > 0, down, 1.0), np.nan)
    ranges = ranges[None, :] + np.random.default_rng(seed).normal(0.0, 0.025, (firings, 16))
    cloud = np.zeros((firings, 16), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("ring", "<u2")])
    cloud["x"] = np.cos(elevation)[None] * np.cos(azimuth)[:, None] * ranges
    cloud["y"] = np.cos(elevation)[None] * np.sin(azimuth)[:, None] * ranges
    cloud["z"] = np.sin(elevation)[None] * ranges
    cloud["ring"] = np.arange(16)[None]
    return cloud


def test_range_smoothing_parameter_reaches_the_core(context):
    from weedseg_ros.core.ground import GroundConfig, PoseCorrector

    node = make_node(context, Parameter("range_smoothing_window", value=4),
                     Parameter("range_smoothing_tolerance", value=0.05))
    harness = Harness(context, node)
    try:
        levelled = harness.collect("/weedseg/levelled", PointCloud2)
        sweep = _organized_sweep(seed=3)
        harness.deliver(node, "/lidar/points", array_to_cloud(sweep, "velodyne", T0))
        assert harness.spin_until(lambda: levelled)
        out = cloud_to_array(levelled[0])
        config = GroundConfig(lidar_to_base=(0.0, 0.0, LIDAR_HEIGHT, 0.0, 0.0, 0.0), nominal_height=BASE_HEIGHT,
                              range_smoothing_window=4, range_smoothing_tolerance=0.05)
        expected, _ = PoseCorrector(config).process(sweep, T0)
        np.testing.assert_allclose(out["z"], expected["z"], atol=1e-5)
        raw, _ = PoseCorrector(GroundConfig(lidar_to_base=config.lidar_to_base, nominal_height=BASE_HEIGHT)).process(sweep, T0)
        assert np.std(out["z"]) < np.std(raw["z"]) / 2  # the floor's height noise, smoothed along the rings
        # A flat (height 1) cloud without a ring field has no known scan lines: published unsmoothed, and said.
        no_ring = np.lib.recfunctions.drop_fields(sweep, "ring", usemask=False).reshape(-1)
        harness.deliver(node, "/lidar/points", array_to_cloud(no_ring, "velodyne", T0 + 100_000_000))
        assert harness.spin_until(lambda: len(levelled) == 2)
        assert node.diagnostics.events_total.get("range_smoothing_skipped") == 1
        unsmoothed, _ = PoseCorrector(GroundConfig(lidar_to_base=config.lidar_to_base, nominal_height=BASE_HEIGHT)).process(no_ring, T0)
        np.testing.assert_allclose(cloud_to_array(levelled[1])["z"], unsmoothed["z"], atol=1e-5)
    finally:
        harness.close()


@pytest.mark.parametrize(
    "override, name",
    [
        (Parameter("inlier_threshold", value=-1.0), "inlier_threshold"),
        (Parameter("sensor", value="radar"), "sensor"),
        (Parameter("lidar_to_base", value=[0.0, 0.0]), "lidar_to_base"),
    ],
)
def test_bad_parameters_fail_with_a_clear_message(context, override, name):
    with pytest.raises(ConfigError, match=f"parameter '{name}'"):
        PoseCorrectorNode(context=context, parameter_overrides=[override])


def test_rejected_ground_estimates_raise_ground_reason_events_and_accepted_ones_do_not(context):
    """A scan whose ground fit is rejected is still levelled and published (with the last good estimate, the
    nominal mounting before the first) and counted as a ``ground_<reason>`` event; an accepted one raises none."""
    node = make_node(context)
    harness = Harness(context, node)
    try:
        levelled = harness.collect("/weedseg/levelled", PointCloud2)
        ground = harness.collect("/weedseg/ground", PoseStamped)
        events = node.diagnostics.events_total

        def no_ground(seed: int) -> np.ndarray:  # every point above the lidar: nothing near the ground
            cloud = ground_cloud(seed=seed)
            cloud["z"] = 1.0
            return cloud

        def sunken(seed: int) -> np.ndarray:  # the ground 0.25 m lower: base_link 0.55 m up, outside height_band
            cloud = ground_cloud(seed=seed)
            cloud["z"] -= 0.25
            return cloud

        scans = [
            (no_ground(10), {"ground_nominal": 1}),  # no good estimate yet: the nominal mounting is used
            (ground_cloud(seed=11), {"ground_nominal": 1}),
            (no_ground(12), {"ground_nominal": 1, "ground_too_few_points": 1}),
            (ground_cloud(seed=13), {"ground_nominal": 1, "ground_too_few_points": 1}),
            (sunken(14), {"ground_nominal": 1, "ground_too_few_points": 1, "ground_implausible_height": 1}),
            (ground_cloud(seed=15), {"ground_nominal": 1, "ground_too_few_points": 1, "ground_implausible_height": 1}),
        ]
        for i, (cloud, expected) in enumerate(scans):
            harness.deliver(node, "/lidar/points", array_to_cloud(cloud, "velodyne", T0 + i * 100_000_000))
            assert events == expected, (i, events)
        assert harness.spin_until(lambda: len(levelled) == len(scans) and len(ground) == len(scans))
        for msg in ground:  # rejected scans keep the last good (or nominal) height, accepted ones measure it
            assert pose_to_matrix(msg.pose)[2, 3] == pytest.approx(BASE_HEIGHT, abs=0.02)
        assert node.diagnostics.drops_total == {}
        assert node.corrector.stats["accepted"] == 3 and node.corrector.stats["rejected"] == 3
    finally:
        harness.close()


def _spin_until(executor, condition, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.05)
    return condition()


@contextlib.contextmanager
def node_and_peer(context, peer_name: str, *overrides):
    """A pose corrector with ``overrides``, a plain peer node and an executor spinning both (torn down after)."""
    node = make_node(context, *overrides)
    peer = rclpy.node.Node(peer_name, context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(peer)
    try:
        yield node, peer, executor
    finally:
        executor.shutdown()
        peer.destroy_node()
        node.destroy_node()


def test_a_silent_input_says_why_no_publisher_an_incompatible_one_or_one_sending_nothing(context):
    # The operator's three cases of "no message on /lidar/points": the driver is not running (or the topic is
    # misnamed), it publishes best effort into a reliable subscription (DDS never matches them), or it is matched
    # but sends nothing.
    with node_and_peer(context, "driver", Parameter("qos.input_reliability", value="reliable"),
                       Parameter("diagnostics.stale_after", value=0.1)) as (node, other, executor):
        lidar = node.resolve_topic_name(graph.topic("lidar_points"))
        time.sleep(0.15)
        status = node.diagnostics.status()
        assert status.level == DiagnosticStatus.WARN
        assert f"no message on {lidar}" in status.message and "no publisher" in status.message
        assert {kv.key: kv.value for kv in status.values}[f"publishers {lidar}"] == "0"

        best_effort = other.create_publisher(PointCloud2, lidar, QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT))
        assert _spin_until(executor, lambda: node.diagnostics.events_total.get("incompatible_qos", 0) >= 1)
        status = node.diagnostics.status()
        assert "incompatible with this subscription (reliability)" in status.message, status.message
        values = {kv.key: kv.value for kv in status.values}
        assert values[f"publishers {lidar}"] == "0" and values[f"incompatible qos last policy {lidar}"] == "reliability"
        assert values["events incompatible_qos"] == "1"

        other.destroy_publisher(best_effort)
        other.create_publisher(PointCloud2, lidar, QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        assert _spin_until(executor, lambda: "1 publisher(s) matched" in node.diagnostics.status().message)


def test_a_subscriber_the_output_qos_cannot_serve_is_counted_and_named(context):
    # A controller asking reliable delivery from a node whose outputs were set best effort gets nothing: the node says so.
    with node_and_peer(context, "controller", Parameter("qos.output_reliability", value="best_effort")) as (
            node, controller, executor):
        levelled = node.resolve_topic_name(graph.topic("levelled"))
        controller.create_subscription(PointCloud2, levelled, lambda msg: None,
                                       QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        assert _spin_until(executor, lambda: node.diagnostics.events_total.get("incompatible_qos", 0) >= 1)
        values = {kv.key: kv.value for kv in node.diagnostics.status().values}
        assert values[f"incompatible qos last policy {levelled}"] == "reliability"
