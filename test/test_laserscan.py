"""LaserScan -> structured cloud: geometry, filtering, times, intensities, rosbags messages, errors."""

from __future__ import annotations

import array

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import LaserScan

from weedseg_ros.errors import LaserScanFormatError
from weedseg_ros.msgs.laserscan import SCAN_DTYPE, scan_angles, scan_to_cloud


def _scan(ranges: list[float], intensities: list[float] | None = None, *, angle_min: float = -np.pi / 4,
          angle_increment: float = np.pi / 8, time_increment: float = 1e-3) -> LaserScan:
    msg = LaserScan()
    msg.angle_min = angle_min
    msg.angle_increment = angle_increment
    msg.angle_max = angle_min + angle_increment * max(len(ranges) - 1, 0)
    msg.time_increment = time_increment
    msg.scan_time = 0.025
    msg.range_min, msg.range_max = 0.1, 30.0
    msg.ranges = array.array("f", ranges)
    msg.intensities = array.array("f", intensities or [])
    return msg


def test_geometry_and_fields() -> None:
    msg = _scan([1.0, 2.0, 3.0, 4.0, 5.0], [10.0, 20.0, 30.0, 40.0, 50.0])
    cloud = scan_to_cloud(msg)
    assert cloud.dtype == SCAN_DTYPE and cloud.shape == (5,)
    angles = -np.pi / 4 + np.pi / 8 * np.arange(5)
    np.testing.assert_allclose(cloud["angle"], angles, rtol=1e-6)
    np.testing.assert_allclose(cloud["x"], np.arange(1, 6) * np.cos(angles), atol=1e-6)
    np.testing.assert_allclose(cloud["y"], np.arange(1, 6) * np.sin(angles), atol=1e-6)
    assert np.all(cloud["z"] == 0)
    np.testing.assert_allclose(cloud["range"], np.hypot(cloud["x"], cloud["y"]), rtol=1e-6)
    np.testing.assert_allclose(cloud["intensity"], [10, 20, 30, 40, 50])
    np.testing.assert_allclose(cloud["time"], np.arange(5) * 1e-3, rtol=1e-6)
    # Beam at angle 0 (index 2) lies on +x, the one at +45 deg (index 4) on the diagonal.
    assert cloud["y"][2] == pytest.approx(0.0, abs=1e-6) and cloud["x"][4] == pytest.approx(cloud["y"][4])


def test_invalid_returns_dropped_but_times_keep_beam_index() -> None:
    ranges = [np.inf, 2.0, np.nan, 0.05, 31.0, -np.inf, 7.0, 30.0, 0.1]
    msg = _scan(ranges, list(range(9)), time_increment=2e-4)
    cloud = scan_to_cloud(msg)
    kept = np.array([1, 6, 7, 8])
    np.testing.assert_allclose(cloud["range"], np.asarray(ranges)[kept])
    np.testing.assert_allclose(cloud["intensity"], kept.astype(float))
    np.testing.assert_allclose(cloud["time"], kept * 2e-4, rtol=1e-6)
    np.testing.assert_allclose(cloud["angle"], scan_angles(msg)[kept], rtol=1e-6)


def test_no_intensities_gives_zero_and_empty_scan_is_empty() -> None:
    cloud = scan_to_cloud(_scan([1.0, 2.0]))
    assert np.all(cloud["intensity"] == 0) and cloud.size == 2
    assert scan_to_cloud(_scan([])).shape == (0,)
    assert scan_to_cloud(_scan([np.inf] * 10)).shape == (0,)


def test_clockwise_scan_and_full_turn() -> None:
    msg = _scan([1.0] * 4, angle_min=np.pi / 2, angle_increment=-np.pi / 2)
    cloud = scan_to_cloud(msg)
    np.testing.assert_allclose(np.stack([cloud["x"], cloud["y"]], 1), [[0, 1], [1, 0], [0, -1], [-1, 0]], atol=1e-6)
    n = 1440
    full = _scan(list(np.full(n, 4.0)), angle_min=-np.pi, angle_increment=2 * np.pi / n, time_increment=0.1 / n)
    cloud = scan_to_cloud(full)
    np.testing.assert_allclose(np.hypot(cloud["x"], cloud["y"]), 4.0, rtol=1e-6)
    assert cloud["time"][-1] == pytest.approx(0.1 * (n - 1) / n, rel=1e-6)


def test_rosbags_duck_typed_scan_matches_rclpy() -> None:
    msg = _scan([1.0, np.inf, 2.5, 3.0], [5.0, 6.0, 7.0, 8.0])
    duck = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(serialize_message(msg), "sensor_msgs/msg/LaserScan")
    assert isinstance(duck.ranges, np.ndarray)
    np.testing.assert_array_equal(scan_to_cloud(duck), scan_to_cloud(msg))


@pytest.mark.parametrize(
    "change",
    [
        {"angle_increment": 0.0},
        {"angle_increment": float("nan")},
        {"angle_increment": float("inf")},
        {"angle_min": float("nan")},
        {"angle_max": float("inf")},
        {"time_increment": float("nan")},
        {"time_increment": -1e-3},
        {"range_min": float("nan")},
        {"range_max": float("nan")},
        {"range_min": -1.0},
        {"range_min": 5.0, "range_max": 1.0},
        {"intensities": array.array("f", [1.0, 2.0])},
    ],
)
def test_malformed_scans_raise(change: dict) -> None:
    msg = _scan([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    for key, value in change.items():
        setattr(msg, key, value)
    with pytest.raises(LaserScanFormatError):
        scan_to_cloud(msg)


def test_malformed_duck_typed_scans_raise() -> None:
    class Duck:
        angle_min, angle_max, angle_increment = 0.0, 1.0, 0.5
        time_increment, scan_time, range_min, range_max = 0.0, 0.1, 0.0, 10.0
        ranges = np.array([1.0, 2.0, 3.0], np.float32)
        intensities = np.zeros(0, np.float32)

    assert scan_to_cloud(Duck()).size == 3
    for name, value in (("ranges", "abc"), ("ranges", np.array(["a", "b"])), ("intensities", [None, None, None]),
                        ("angle_increment", "0.1"), ("angle_increment", True), ("ranges", None)):
        duck = Duck()
        setattr(duck, name, value)
        with pytest.raises(LaserScanFormatError):
            scan_to_cloud(duck)
    with pytest.raises(LaserScanFormatError):
        scan_to_cloud(object())
