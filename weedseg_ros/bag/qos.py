"""QoS of recorded topics: offered profiles as the ROS graph reports them, named presets, the profile to
replay a topic with, and the conversion between rclpy's ``QoSProfile`` and rosbags' ``Qos`` (the enum
numbering is the same RMW numbering)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from weedseg_ros.errors import BagError

__all__ = ["INFINITE_NS", "QOS_PRESETS", "offered_qos", "replay_qos", "resolve_qos", "to_rosbags_qos", "to_rclpy_qos"]

INFINITE_NS = 2**63 - 1
"""RMW_DURATION_INFINITE in nanoseconds (written as sec 9223372036, nsec 854775807)."""


def offered_qos(reliability: ReliabilityPolicy, durability: DurabilityPolicy) -> QoSProfile:
    """An offered profile as the ROS graph reports it (and ``ros2 bag record`` stores it).

    Graph endpoint info carries no history/depth (history UNKNOWN, depth 0) and reports unset durations
    as infinite; keeping that shape makes our recordings indistinguishable from rosbag2's.
    """
    infinite = Duration(nanoseconds=INFINITE_NS)
    return QoSProfile(
        history=HistoryPolicy.UNKNOWN,
        depth=0,
        reliability=reliability,
        durability=durability,
        deadline=infinite,
        lifespan=infinite,
        liveliness=LivelinessPolicy.AUTOMATIC,
        liveliness_lease_duration=infinite,
    )


QOS_PRESETS: dict[str, QoSProfile] = {
    "sensor": offered_qos(ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE),
    "reliable": offered_qos(ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE),
    "latched": offered_qos(ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL),
}
"""Named offered profiles for :meth:`BagWriter.add_topic` (``qos="sensor"`` etc.)."""


def _qos_time(duration: Duration) -> QosTime:
    sec, nsec = divmod(int(duration.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def to_rosbags_qos(profile: QoSProfile) -> Qos:
    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        _qos_time(profile.deadline),
        _qos_time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        _qos_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def _duration(value: QosTime) -> Duration:
    """A stored duration as rclpy Duration; infinite (or larger) stays infinite."""
    total = int(value.sec) * 1_000_000_000 + int(value.nsec)
    return Duration(nanoseconds=min(max(total, 0), INFINITE_NS))


def _enum(policy: type, value: Any, fallback: Any) -> Any:
    try:
        return policy(int(value.value))
    except ValueError:
        return fallback


def to_rclpy_qos(qos: Qos) -> QoSProfile:
    return QoSProfile(
        history=_enum(HistoryPolicy, qos.history, HistoryPolicy.UNKNOWN),
        depth=max(int(qos.depth), 0),
        reliability=_enum(ReliabilityPolicy, qos.reliability, ReliabilityPolicy.UNKNOWN),
        durability=_enum(DurabilityPolicy, qos.durability, DurabilityPolicy.UNKNOWN),
        deadline=_duration(qos.deadline),
        lifespan=_duration(qos.lifespan),
        liveliness=_enum(LivelinessPolicy, qos.liveliness, LivelinessPolicy.UNKNOWN),
        liveliness_lease_duration=_duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def replay_qos(offered: Sequence[QoSProfile], depth: int = 1000) -> QoSProfile:
    """The profile to republish a topic with, from the profiles its publishers offered when recorded.

    Like rosbag2's player: reliable only if every recorded publisher was reliable (a reliable publisher
    also serves best-effort subscribers, so topics without recorded QoS default to reliable), transient
    local only if all were.  History is KEEP_LAST with a large ``depth`` so a burst is never dropped
    from the writer queue, and deadline/lifespan are left unset so late replayed messages are not expired.
    """
    if depth < 1:
        raise BagError(f"replay history depth must be >= 1, got {depth}")
    reliabilities = {p.reliability for p in offered}
    durabilities = {p.durability for p in offered}
    reliable = not offered or reliabilities == {ReliabilityPolicy.RELIABLE}
    latched = bool(offered) and durabilities == {DurabilityPolicy.TRANSIENT_LOCAL}
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def resolve_qos(qos: str | QoSProfile | Sequence[QoSProfile]) -> list[QoSProfile]:
    if isinstance(qos, str):
        try:
            return [QOS_PRESETS[qos]]
        except KeyError as err:
            raise BagError(f"qos must be one of {sorted(QOS_PRESETS)} or a QoSProfile, got {qos!r}") from err
    if isinstance(qos, QoSProfile):
        return [qos]
    profiles = list(qos)
    if not all(isinstance(p, QoSProfile) for p in profiles):
        raise BagError(f"qos must be a preset name, a QoSProfile or a list of QoSProfile, got {qos!r}")
    return profiles
