"""builtin_interfaces/Time <-> int nanoseconds."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Header

from weedseg_ros.errors import StampError
from weedseg_ros.msgs.time import NS_PER_SEC, ns_to_stamp, stamp_to_ns

INT32_MAX = 2**31 - 1


@pytest.mark.parametrize(
    "ns, sec, nanosec",
    [
        (0, 0, 0),
        (1, 0, 1),
        (999_999_999, 0, 999_999_999),
        (1_000_000_000, 1, 0),
        (1_700_000_000_123_456_789, 1_700_000_000, 123_456_789),
        (-1, -1, 999_999_999),  # floor division: nanosec stays in [0, 1e9)
        (-(2**31) * NS_PER_SEC, -(2**31), 0),
        (INT32_MAX * NS_PER_SEC + 999_999_999, INT32_MAX, 999_999_999),
    ],
)
def test_ns_to_stamp_and_back(ns, sec, nanosec):
    stamp = ns_to_stamp(ns)
    assert isinstance(stamp, Time)
    assert (stamp.sec, stamp.nanosec) == (sec, nanosec)
    assert stamp_to_ns(stamp) == ns
    assert type(stamp_to_ns(stamp)) is int
    again = deserialize_message(serialize_message(Header(stamp=stamp)), Header).stamp
    assert stamp_to_ns(again) == ns


def test_exact_beyond_float_precision():
    ns = 1_700_000_000_000_000_001  # not representable as float64
    assert float(ns) != ns
    assert stamp_to_ns(ns_to_stamp(ns)) == ns
    assert stamp_to_ns(ns_to_stamp(np.int64(ns))) == ns


def test_duck_typed_rosbags_and_ros1_stamps():
    store = get_typestore(Stores.ROS2_JAZZY)
    bag_time = store.types["builtin_interfaces/msg/Time"](sec=12, nanosec=345)
    assert stamp_to_ns(bag_time) == 12 * NS_PER_SEC + 345
    assert stamp_to_ns(SimpleNamespace(sec=np.int32(3), nanosec=np.uint32(7))) == 3 * NS_PER_SEC + 7
    assert stamp_to_ns(SimpleNamespace(secs=2, nsecs=5)) == 2 * NS_PER_SEC + 5


@pytest.mark.parametrize(
    "stamp, message",
    [
        (SimpleNamespace(sec=1, nanosec=NS_PER_SEC), "outside"),
        (SimpleNamespace(sec=1, nanosec=-1), "outside"),
        (SimpleNamespace(sec=1.5, nanosec=0), "not an integer"),
        (SimpleNamespace(sec=1, nanosec=2.0), "not an integer"),
        (SimpleNamespace(sec=True, nanosec=0), "not an integer"),
        (SimpleNamespace(sec="1", nanosec=0), "not an integer"),
        (SimpleNamespace(seconds=1), "no sec/nanosec"),
        (1_000, "no sec/nanosec"),
    ],
)
def test_stamp_to_ns_refuses_bad_stamps(stamp, message):
    with pytest.raises(StampError, match=message):
        stamp_to_ns(stamp)


@pytest.mark.parametrize("ns", [(INT32_MAX + 1) * NS_PER_SEC, -(2**31) * NS_PER_SEC - 1, 1.5, 2.0, True, "5", None])
def test_ns_to_stamp_refuses_unrepresentable(ns):
    with pytest.raises(StampError):
        ns_to_stamp(ns)
