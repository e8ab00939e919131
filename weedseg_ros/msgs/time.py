"""ROS stamps <-> int nanoseconds (the one stamp type used in the core).

``builtin_interfaces/Time`` holds ``sec`` (int32) and ``nanosec`` (uint32, < 1e9).  Converting to a plain
Python ``int`` of nanoseconds keeps arithmetic exact (a float64 of nanoseconds since 1970 loses precision
below ~256 ns).  Both functions refuse values that have no valid representation with :class:`StampError`
instead of silently wrapping.  :func:`make_header` builds the ``std_msgs/Header`` of every message the
``msgs`` encoders write.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from weedseg_ros.errors import StampError

__all__ = ["NS_PER_SEC", "stamp_to_ns", "ns_to_stamp", "make_header"]

NS_PER_SEC = 1_000_000_000
_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1


def _as_int(value: Any, what: str) -> int:
    """``value`` as a Python int; bools, floats (lossy beyond 2**53 ns, ~104 days) and others refused."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise StampError(f"{what}={value!r} is not an integer")
    return int(value)


def stamp_to_ns(stamp: Any) -> int:
    """Nanoseconds of a stamp with ``sec`` and ``nanosec`` (rclpy or duck-typed rosbags message).

    ROS 1 style ``secs``/``nsecs`` attributes are accepted too.  ``nanosec`` must be in ``[0, 1e9)``.
    """
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        sec_value, nsec_value = stamp.sec, stamp.nanosec
    elif hasattr(stamp, "secs") and hasattr(stamp, "nsecs"):
        sec_value, nsec_value = stamp.secs, stamp.nsecs
    else:
        raise StampError(f"{type(stamp).__name__} has no sec/nanosec fields")
    sec = _as_int(sec_value, "sec")
    nanosec = _as_int(nsec_value, "nanosec")
    if not 0 <= nanosec < NS_PER_SEC:
        raise StampError(f"nanosec={nanosec} is outside [0, 1e9)")
    return sec * NS_PER_SEC + nanosec


def ns_to_stamp(ns: int) -> Time:
    """A ``builtin_interfaces.msg.Time`` for ``ns`` nanoseconds (floor division keeps nanosec >= 0)."""
    value = _as_int(ns, "ns")
    sec, nanosec = divmod(value, NS_PER_SEC)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise StampError(f"{value} ns does not fit a builtin_interfaces/Time (sec must be int32)")
    return Time(sec=sec, nanosec=nanosec)


def make_header(frame_id: Any, stamp_ns: int, error: type[Exception], what: str | None = None) -> Header:
    """The ``std_msgs/Header`` of a message being encoded: ``frame_id`` and the stamp of ``stamp_ns``.

    A ``frame_id`` that is not a str raises ``error``.  A stamp with no ``builtin_interfaces/Time``
    equivalent raises ``error("bad stamp for <what>: ...")`` when ``what`` is given, else the
    :class:`StampError` itself.
    """
    if not isinstance(frame_id, str):
        raise error(f"frame_id must be a str, got {type(frame_id).__name__}")
    try:
        stamp = ns_to_stamp(stamp_ns)
    except StampError as err:
        if what is None:
            raise
        raise error(f"bad stamp for {what}: {err}") from err
    return Header(frame_id=frame_id, stamp=stamp)
