"""scan_integrator node with real rclpy: levelled scans + odometry -> integrated cloud in odom."""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2

from test_node_harness import Harness
from weedseg_ros.core.transforms import planar_transform
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.geometry import matrix_to_pose
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.scan_integrator import ScanIntegratorNode

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def odometry(stamp_ns: int, x: float, frame: str = "odom", child: str = "base_link") -> Odometry:
    msg = Odometry()
    msg.header.frame_id = frame
    msg.child_frame_id = child
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.pose.pose = matrix_to_pose(planar_transform(x, 0.0, 0.0))
    return msg


def scan(stamp_ns: int, tag: int) -> PointCloud2:
    """Three points 1 m ahead of base_footprint; ``ring`` carries ``tag`` to recognise the scan.

    ``time`` (s after the scan stamp, as the velodyne driver gives it) is 0: the points are placed with the
    pose at the scan stamp."""
    cloud = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"),
                               ("time", "<f4")])
    cloud["x"] = 1.0
    cloud["y"] = [-0.1, 0.0, 0.1]
    cloud["ring"] = tag
    return array_to_cloud(cloud, "base_footprint", stamp_ns)


def x_of_tag(msg: PointCloud2, tag: int) -> np.ndarray:
    cloud = cloud_to_array(msg)
    return cloud["x"][cloud["ring"] == tag]


def with_odometry_to_100_ms(harness: Harness, node: ScanIntegratorNode) -> tuple[list, dict]:
    """The integrated clouds to come and the drop counts, after odometry at T0 (x 0) and T0 + 100 ms (x 0.1)."""
    integrated = harness.collect("/weedseg/integrated", PointCloud2)
    harness.deliver(node, "/odom", odometry(T0, 0.0))
    harness.deliver(node, "/odom", odometry(T0 + 100 * MS, 0.1))
    return integrated, node.diagnostics.drops_total


def test_scans_placed_at_their_own_stamp_wait_and_drop_reasons(context):
    node = ScanIntegratorNode(context=context, parameter_overrides=[Parameter("wait_queue_size", value=2)])
    harness = Harness(context, node)
    try:
        integrated, drops = with_odometry_to_100_ms(harness, node)
        assert harness.spin_until(lambda: len(node.history) == 2)
        harness.publish("/weedseg/levelled", scan(T0 - 50 * MS, 1))  # before the odometry history
        assert harness.spin_until(lambda: drops.get("pose_older_than_history") == 1), drops

        harness.publish("/weedseg/levelled", scan(T0 + 50 * MS, 2))
        assert harness.spin_until(lambda: len(integrated) == 1)
        out = integrated[0]
        assert out.header.frame_id == "odom"
        assert out.header.stamp == ns_to_stamp(T0 + 50 * MS)
        assert "age" in cloud_to_array(out).dtype.names
        np.testing.assert_allclose(x_of_tag(out, 2), 1.05, atol=1e-5)  # interpolated at the scan stamp

        # Bad inputs: odometry in a wrong frame, scan with a zero stamp, scan in a wrong frame.
        harness.deliver(node, "/odom", odometry(T0 + 120 * MS, 0.12, frame="map"))
        assert harness.spin_until(lambda: drops.get("wrong_frame") == 1), drops
        not_finite = odometry(T0 + 130 * MS, 0.13)
        not_finite.pose.pose.orientation.w = float("nan")
        harness.deliver(node, "/odom", not_finite)
        assert harness.spin_until(lambda: drops.get("bad_transform") == 1), drops
        zero = scan(T0, 3)
        zero.header.stamp.sec, zero.header.stamp.nanosec = 0, 0
        harness.publish("/weedseg/levelled", zero)
        wrong = scan(T0 + 60 * MS, 3)
        wrong.header.frame_id = "base_link"
        harness.publish("/weedseg/levelled", wrong)
        assert harness.spin_until(lambda: drops.get("wrong_frame") == 2 and drops.get("bad_stamp") == 1), drops

        # Scans newer than the odometry wait (queue of 2: the oldest of three overflows) ...
        for i, tag in enumerate((4, 5, 6)):
            harness.publish("/weedseg/levelled", scan(T0 + (150 + 10 * i) * MS, tag))
        assert harness.spin_until(lambda: drops.get("odometry_wait_overflow") == 1), drops
        harness.spin_for(0.1)
        assert len(integrated) == 1
        # ... and are placed with the pose at their own stamp once odometry catches up.
        harness.deliver(node, "/odom", odometry(T0 + 200 * MS, 0.2))
        assert harness.spin_until(lambda: len(integrated) == 3)
        last = integrated[-1]
        assert last.header.stamp == ns_to_stamp(T0 + 170 * MS)
        np.testing.assert_allclose(x_of_tag(last, 5), 1.16, atol=1e-5)
        np.testing.assert_allclose(x_of_tag(last, 6), 1.17, atol=1e-5)
        assert x_of_tag(last, 2).size == 3  # earlier scans stay integrated
        assert x_of_tag(last, 4).size == 0  # the overflowed scan was never placed
    finally:
        harness.close()


def test_bad_parameter(context):
    with pytest.raises(ConfigError, match="parameter 'max_scans'"):
        ScanIntegratorNode(context=context, parameter_overrides=[Parameter("max_scans", value=0)])


def test_scan_before_any_odometry_waits_for_it(context):
    node = ScanIntegratorNode(context=context)
    harness = Harness(context, node)
    try:
        integrated = harness.collect("/weedseg/integrated", PointCloud2)
        harness.publish("/weedseg/levelled", scan(T0 + 50 * MS, 7))
        assert harness.spin_until(lambda: len(node.waiting) == 1)
        harness.deliver(node, "/odom", odometry(T0, 0.0))
        assert harness.spin_until(lambda: len(node.history) == 1)
        assert not integrated
        harness.deliver(node, "/odom", odometry(T0 + 100 * MS, 0.2))
        assert harness.spin_until(lambda: len(integrated) == 1)
        np.testing.assert_allclose(x_of_tag(integrated[0], 7), 1.1, atol=1e-5)
        assert node.diagnostics.drops_total == {}
    finally:
        harness.close()


def test_bag_loop_clock_jump_recovers(context):
    node = ScanIntegratorNode(context=context)
    harness = Harness(context, node)
    try:
        integrated = harness.collect("/weedseg/integrated", PointCloud2)
        for loop in range(2):  # the same recording played twice: stamps jump back by 5 s
            for i in range(3):
                harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS, 0.1 * i))
            harness.publish("/weedseg/levelled", scan(T0 + 150 * MS, 10 + loop))
            assert harness.spin_until(lambda: len(integrated) == loop + 1)
            for i in range(3, 50):
                harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS, 0.1 * i))
        assert node.diagnostics.events_total.get("clock_jump") == 1
        last = integrated[-1]
        np.testing.assert_allclose(x_of_tag(last, 11), 1.15, atol=1e-5)
        assert x_of_tag(last, 10).size == 0  # the first loop's scans were forgotten
    finally:
        harness.close()


def test_console_script_runs_with_the_parameter_file_and_stops_cleanly_on_sigint(context):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    process = subprocess.Popen(
        [sys.executable, "-m", "weedseg_ros.nodes.scan_integrator", "--ros-args", "--params-file", str(repo / "config" / "weedseg.yaml")],
        env=dict(os.environ, PYTHONPATH=str(repo)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    probe = rclpy.node.Node("sigint_probe", context=context)
    try:
        deadline = time.monotonic() + 30.0
        while "scan_integrator" not in probe.get_node_names() and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.1)
        assert "scan_integrator" in probe.get_node_names(), process.communicate(timeout=10)
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=30)
        assert process.returncode == 0, stderr
        assert "Traceback" not in stderr
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
        probe.destroy_node()


def test_max_wait_drops_a_scan_that_waited_too_long_counted_and_never_placed(context):
    node = ScanIntegratorNode(context=context, parameter_overrides=[Parameter("max_wait", value=0.15)])
    harness = Harness(context, node)
    try:
        integrated, drops = with_odometry_to_100_ms(harness, node)
        harness.deliver(node, "/weedseg/levelled", scan(T0 + 150 * MS, 1))  # newer than the odometry: waits
        harness.deliver(node, "/weedseg/levelled", scan(T0 + 250 * MS, 2))  # 100 ms newer: scan 1 still waits
        assert [stamp for stamp, *_ in node.waiting] == [T0 + 150 * MS, T0 + 250 * MS] and drops == {}
        harness.deliver(node, "/weedseg/levelled", scan(T0 + 350 * MS, 3))  # 200 ms > max_wait newer than scan 1
        assert drops == {"odometry_wait_timeout": 1}, drops
        assert [stamp for stamp, *_ in node.waiting] == [T0 + 250 * MS, T0 + 350 * MS]
        harness.deliver(node, "/odom", odometry(T0 + 400 * MS, 0.4))
        assert harness.spin_until(lambda: len(integrated) == 2)
        assert [m.header.stamp for m in integrated] == [ns_to_stamp(T0 + 250 * MS), ns_to_stamp(T0 + 350 * MS)]
        last = integrated[-1]
        np.testing.assert_allclose(x_of_tag(last, 2), 1.25, atol=1e-5)
        np.testing.assert_allclose(x_of_tag(last, 3), 1.35, atol=1e-5)
        assert x_of_tag(last, 1).size == 0  # dropped, not placed with a pose of another time
        assert drops == {"odometry_wait_timeout": 1}, drops
    finally:
        harness.close()


def test_odometry_jumps_beyond_jump_translation_or_jump_rotation_are_reported_and_nothing_else(context):
    """A step between consecutive odometry poses larger than ``odometry.jump_translation`` [m] or
    ``odometry.jump_rotation`` [rad] is an ``odometry_jump`` event (reported, the pose is still used); smaller
    steps are not.  The thresholds are set off their defaults (0.5, 0.5), which would judge these steps the
    other way round, so the parameters are seen to reach the core."""
    node = ScanIntegratorNode(context=context, parameter_overrides=[
        Parameter("odometry.jump_translation", value=0.6), Parameter("odometry.jump_rotation", value=0.4)])
    harness = Harness(context, node)
    try:
        events = node.diagnostics.events_total

        def pose(i: int, x: float, yaw: float) -> Odometry:
            msg = odometry(T0 + i * 100 * MS, 0.0)
            msg.pose.pose = matrix_to_pose(planar_transform(x, 0.0, yaw))
            return msg

        harness.deliver(node, "/odom", pose(0, 0.0, 0.0))
        harness.deliver(node, "/odom", pose(1, 0.55, 0.0))  # 0.55 m: a jump for the default, not for 0.6
        assert events == {}, events
        harness.deliver(node, "/odom", pose(2, 1.25, 0.0))  # 0.7 m
        assert events == {"odometry_jump": 1}, events
        harness.deliver(node, "/odom", pose(3, 1.25, 0.35))  # 0.35 rad
        assert events == {"odometry_jump": 1}, events
        harness.deliver(node, "/odom", pose(4, 1.25, 0.8))  # 0.45 rad: not a jump for the default, one for 0.4
        assert events == {"odometry_jump": 2}, events
        harness.deliver(node, "/odom", pose(5, 1.3, 0.8))
        assert events == {"odometry_jump": 2} and node.diagnostics.drops_total == {}, events
        assert len(node.history) == 6  # reported only: every pose is kept
    finally:
        harness.close()
