"""A node's diagnostics: counts of inputs, outputs, processing time, drops, events; ``/diagnostics``.

:class:`NodeDiagnostics` counts inputs, processing time, outputs and drops by reason, logs each drop reason
throttled, and publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` (1 Hz default).  An input
it watches shows its matched publishers (``publishers <input>``), and a silent expected input says why: no
publisher, a publisher whose QoS the subscription cannot accept (the DDS incompatible-QoS event: its messages
never arrive), or publishers that send nothing.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import traceback
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile

from weedseg_ros import graph
from weedseg_ros.core.config import param, validate

__all__ = ["DiagnosticsConfig", "NodeDiagnostics"]


@dataclasses.dataclass(frozen=True)
class DiagnosticsConfig:
    """How a node reports on ``/diagnostics`` and in its log (parameters ``diagnostics.*``)."""

    period: float = param(1.0, f"period of the {graph.topic('diagnostics')} status [s]", min=0.05, max=60.0)
    log_throttle: float = param(5.0, "minimum interval between two log lines of the same drop reason [s]", min=0.0, max=3600.0, advanced=True)
    stale_after: float = param(3.0, "an input silent for this long makes the status WARN [s]", min=0.1, max=3600.0, advanced=True)

    def __post_init__(self) -> None:
        validate(self)


class _Counts:
    """Messages received / published, drops, events and unmatched inputs by key, processed messages and their
    processing time; kept twice by :class:`NodeDiagnostics`: over the current period and since start."""

    def __init__(self) -> None:
        self.received: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.drops: dict[str, int] = {}
        self.events: dict[str, int] = {}
        self.unmatched: dict[str, int] = {}
        self.skipped: dict[str, int] = {}  # by input: messages its queue replaced while the node was busy
        self.processed = 0
        self.time_sum = 0.0
        self.time_max = 0.0

    def add(self, kind: str, key: str, count: int = 1) -> int:
        """Count ``count`` under ``key`` in the ``kind`` table ('received', 'published', 'drops', 'events', 'unmatched',
        'skipped')."""
        table = getattr(self, kind)
        table[key] = table.get(key, 0) + count
        return table[key]

    def add_processed(self, seconds: float) -> None:
        self.processed += 1
        self.time_sum += seconds
        self.time_max = max(self.time_max, seconds)

    def copy(self) -> "_Counts":
        copied = _Counts()
        copied.received, copied.published = dict(self.received), dict(self.published)
        copied.drops, copied.events, copied.unmatched = dict(self.drops), dict(self.events), dict(self.unmatched)
        copied.skipped = dict(self.skipped)
        copied.processed, copied.time_sum, copied.time_max = self.processed, self.time_sum, self.time_max
        return copied


def _mean_time(counts: _Counts) -> float:
    return counts.time_sum / counts.processed if counts.processed else 0.0


class NodeDiagnostics:
    """Counts a node's inputs, outputs, processing time and drops; publishes them on ``/diagnostics``."""

    def __init__(self, node: Node, config: DiagnosticsConfig) -> None:
        self._node = node
        self._config = config
        self._lock = threading.Lock()
        self._window = _Counts()
        self._total = _Counts()
        self._window_start = time.monotonic()
        self._started = self._window_start
        self._last_input: dict[str, float] = {}
        self._expected: list[str] = []
        self._publisher_counts: dict[str, Callable[[], int]] = {}  # by input: its subscription's matched publishers
        self._incompatible: dict[str, str] = {}  # by input or output: the last incompatible QoS policy
        self._loggers: dict[str, Any] = {}
        self._last_logged: dict[str, float] = {}  # monotonic time of each reason's last log line
        self._publisher = node.create_publisher(DiagnosticArray, graph.topic("diagnostics"), QoSProfile(depth=10))
        self._group = MutuallyExclusiveCallbackGroup()
        self._timer = node.create_timer(config.period, self.publish, callback_group=self._group)

    @property
    def drops_total(self) -> dict[str, int]:
        """Drops by reason since start."""
        return self._total.drops

    @property
    def events_total(self) -> dict[str, int]:
        """Events by reason since start."""
        return self._total.events

    @property
    def unmatched_total(self) -> dict[str, int]:
        """Inputs left unused by design, by reason, since start."""
        return self._total.unmatched

    @property
    def received_total(self) -> dict[str, int]:
        """Messages received by input since start."""
        return self._total.received

    @property
    def published_total(self) -> dict[str, int]:
        """Messages published by topic since start."""
        return self._total.published

    @property
    def processed_total(self) -> int:
        """Messages handled successfully since start."""
        return self._total.processed

    def _count(self, kind: str, key: str, count: int = 1) -> int:
        """Count ``count`` in the period and in the totals; the total count."""
        with self._lock:
            self._window.add(kind, key, count)
            return self._total.add(kind, key, count)

    # counting ------------------------------------------------------------------------------------
    def expect_input(self, name: str) -> None:
        """Register an input whose silence (``diagnostics.stale_after``) makes the status WARN."""
        if name not in self._expected:
            self._expected.append(name)

    def watch_publishers(self, name: str, publisher_count: Callable[[], int]) -> None:
        """Report input ``name``'s matched publishers (``publisher_count()``, e.g. the subscription's
        ``get_publisher_count``) in the status and name their absence when the input is silent."""
        self._publisher_counts[name] = publisher_count

    def incompatible_qos(self, name: str, policy: str, message: str) -> None:
        """A DDS incompatible-QoS event on ``name`` (an input or output): counted (``events incompatible_qos``),
        logged (throttled) and remembered as the reason a silent input hears nothing."""
        with self._lock:
            self._incompatible[name] = policy
        self.event("incompatible_qos", f"{name}: {message}")

    def received(self, name: str) -> None:
        """Count one message received on input ``name``."""
        with self._lock:  # status() copies _last_input under the lock
            self._window.add("received", name)
            self._total.add("received", name)
            self._last_input[name] = time.monotonic()

    def skipped(self, name: str, count: int) -> None:
        """Count ``count`` messages of input ``name`` its queue replaced by newer ones (also a drop, by reason)."""
        self._count("skipped", name, count)

    def processed(self, seconds: float) -> None:
        """Count one successfully handled message and its processing time."""
        with self._lock:
            self._window.add_processed(seconds)
            self._total.add_processed(seconds)

    def published(self, topic: str) -> None:
        """Count one message published on ``topic``."""
        self._count("published", topic)

    def _logger(self, reason: str) -> Any:
        # One child logger per reason: the log line names its reason's logger (``<node>.<reason>``).
        logger = self._loggers.get(reason)
        if logger is None:
            logger = self._node.get_logger().get_child(reason)
            self._loggers[reason] = logger
        return logger

    def _log_due(self, reason: str) -> bool:
        """Whether a line of ``reason`` may be logged now (``log_throttle`` per reason): decided here, before
        rclpy's logger, whose throttling itself costs a caller lookup on every call."""
        now = time.monotonic()
        last = self._last_logged.get(reason)
        if last is not None and now - last < self._config.log_throttle:
            return False
        self._last_logged[reason] = now
        return True

    def drop(self, reason: str, message: str, count: int = 1) -> None:
        """Count ``count`` dropped inputs under ``reason`` and log ``message`` (throttled per reason)."""
        count = self._count("drops", reason, count)
        if self._log_due(reason):
            self._logger(reason).warning(f"dropped ({reason}, {count} so far): {message}")

    def event(self, reason: str, message: str) -> None:
        """Count and log (throttled per reason) something worth a WARN that did not drop the input.

        E.g. a rejected ground estimate (the last good one was used), a clock jump, an odometry jump.
        """
        count = self._count("events", reason)
        if self._log_due(reason):
            self._logger(reason).warning(f"{message} ({reason}, {count} so far)")

    def unmatched(self, reason: str, message: str) -> None:
        """Count an input left unused by design (no log, no WARN): e.g. a 30 Hz camera's images that the
        approximate-time policy passes over for a 10 Hz lidar."""
        self._count("unmatched", reason)

    def internal_error(self, where: str, error: BaseException) -> None:
        """Count a bug hit while handling ``where`` and log it with its traceback (throttled)."""
        self._count("drops", "internal_error")
        if not self._log_due("internal_error"):
            return
        text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
        self._logger("internal_error").error(
            f"internal error while handling {where} (message dropped, node keeps running; please report):\n{text}")

    # reporting -----------------------------------------------------------------------------------
    def status(self) -> DiagnosticStatus:
        """The status of the period since the last call (resets the period counters)."""
        now = time.monotonic()
        with self._lock:
            window, self._window = self._window, _Counts()
            elapsed = max(now - self._window_start, 1e-9)
            self._window_start = now
            last_input = dict(self._last_input)
            incompatible = dict(self._incompatible)
            total = self._total.copy()
        publishers = {name: self._matched_publishers(count) for name, count in self._publisher_counts.items()}
        level, problems = DiagnosticStatus.OK, []
        window_drops = sum(window.drops.values())
        if window_drops:
            level = DiagnosticStatus.WARN
            problems.append(
                f"dropped {window_drops} in {elapsed:.1f} s ("
                + ", ".join(f"{r}: {n}" for r, n in sorted(window.drops.items()))
                + ")"
            )
        if window.events:
            level = DiagnosticStatus.WARN
            problems.append(", ".join(f"{r}: {n}" for r, n in sorted(window.events.items())))
        for name in self._expected:
            silent = now - last_input.get(name, self._started)
            if silent > self._config.stale_after:
                level = max(level, DiagnosticStatus.WARN)
                problems.append(f"no message on {name} for {silent:.1f} s" + _silence_cause(
                    publishers.get(name), incompatible.get(name)))
        if window.drops.get("internal_error") or (window_drops and not window.processed):
            level = DiagnosticStatus.ERROR
        values = [KeyValue(key=f"rate {name} [Hz]", value=f"{window.received.get(name, 0) / elapsed:.2f}")
                  for name in sorted(set(self._expected) | set(window.received))]
        values += [KeyValue(key=f"published {topic} [Hz]", value=f"{n / elapsed:.2f}") for topic, n in sorted(window.published.items())]
        values += [KeyValue(key=f"publishers {name}", value=str(n)) for name, n in sorted(publishers.items()) if n is not None]
        values += [KeyValue(key=f"incompatible qos last policy {name}", value=policy) for name, policy in sorted(incompatible.items())]
        values += [
            KeyValue(key="processing time mean [ms]", value=f"{1000.0 * _mean_time(window):.3f}"),
            KeyValue(key="processing time max [ms]", value=f"{1000.0 * window.time_max:.3f}"),
            KeyValue(key="processing time mean since start [ms]", value=f"{1000.0 * _mean_time(total):.3f}"),
            KeyValue(key="processing time max since start [ms]", value=f"{1000.0 * total.time_max:.3f}"),
            KeyValue(key="processed since start", value=str(total.processed)),
            KeyValue(key="dropped since start", value=str(sum(total.drops.values()))),
        ]
        values += [KeyValue(key=f"drops {reason}", value=str(n)) for reason, n in sorted(total.drops.items())]
        values += [KeyValue(key=f"events {reason}", value=str(n)) for reason, n in sorted(total.events.items())]
        values += [KeyValue(key=f"unmatched {reason}", value=str(n)) for reason, n in sorted(total.unmatched.items())]
        values += [KeyValue(key=f"published since start {t}", value=str(n)) for t, n in sorted(total.published.items())]
        values += [KeyValue(key=f"received since start {name}", value=str(n)) for name, n in sorted(total.received.items())]
        values += [KeyValue(key=f"skipped since start {name}", value=str(n)) for name, n in sorted(total.skipped.items())]
        queue_lengths = getattr(self._node, "queue_lengths", None)
        if callable(queue_lengths):
            values += [KeyValue(key=f"queue {name}", value=str(n)) for name, n in sorted(queue_lengths().items())]
        return DiagnosticStatus(
            level=level,
            name=f"weedseg_ros: {self._node.get_fully_qualified_name()}",
            message="; ".join(problems) if problems else "ok",
            hardware_id="weedseg_ros",
            values=values,
        )

    @staticmethod
    def _matched_publishers(publisher_count: Callable[[], int]) -> int | None:
        """The matched publishers, or None while the subscription is being destroyed (node stopping)."""
        try:
            return int(publisher_count())
        except RuntimeError:  # rclpy's InvalidHandle: the subscription is gone
            return None

    def publish(self) -> None:
        """Publish the current status on ``/diagnostics``."""
        status = self.status()
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)


def _silence_cause(publishers: int | None, incompatible_policy: str | None) -> str:
    """Why a silent input hears nothing, for its status line ('' when the publishers are not known)."""
    if publishers is None:
        return ""
    if publishers > 0:
        return f" ({publishers} publisher(s) matched, sending nothing)"
    if incompatible_policy is not None:
        return (f": its publisher's QoS is incompatible with this subscription ({incompatible_policy}), so no "
                "message of it arrives")
    return ": no publisher (is the driver running, and the topic name or remapping right?)"
