"""``weedseg_ros record --out DIR --topics ...``: record topics into a rosbag2 recording, CDR unchanged.

Topics are subscribed as soon as they appear in the ROS graph (like ``ros2 bag record``), with raw
subscriptions so the serialised bytes go into the bag as received.  The subscription QoS follows what the
publishers offer (graph endpoint info): reliable only if every publisher is reliable (a best-effort
subscription would otherwise miss nothing but a reliable one would match no best-effort publisher),
transient-local only if all are; ``--qos`` forces a reliability.  The offered profiles are stored in the
metadata exactly as the graph reports them.  SIGINT/SIGTERM or ``--duration`` stop the recording cleanly:
subscriptions go first, then the bag is closed, so the recording is always valid.

In-process use (e.g. the demo), with the node spun by the caller's executor::

    with BagWriter(out, storage="mcap") as bag, Recorder(node, bag, RecordOptions(topics=("/odom",))):
        ...  # spin the node; messages are written as they arrive
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from weedseg_ros.bag.types import message_class
from weedseg_ros.bag.writer import STORAGES, BagWriter
from weedseg_ros.errors import BagError, ConfigError, WeedsegError
from weedseg_ros.tools.cli import console_main
from weedseg_ros.tools.replay import report
from weedseg_ros.tools.ros_process import ros_node, stop_on_signals

__all__ = ["RecordOptions", "RecordResult", "Recorder", "add_arguments", "main", "record", "run"]


@dataclass(frozen=True)
class RecordOptions:
    """What and how to record; fields match the command-line options of ``weedseg_ros record``."""

    topics: tuple[str, ...]
    qos: str = "auto"  # "auto" | "reliable" | "best_effort"
    depth: int = 1000
    discovery_period_s: float = 0.1

    def __post_init__(self) -> None:
        if not self.topics:
            raise ConfigError("the topic list is empty; name at least one topic to record")
        for topic in self.topics:
            if not isinstance(topic, str) or not topic.strip("/"):
                raise ConfigError(f"invalid topic name {topic!r}")
        if self.qos not in ("auto", "reliable", "best_effort"):
            raise ConfigError(f"qos must be 'auto', 'reliable' or 'best_effort', got {self.qos!r}")
        if self.depth < 1:
            raise ConfigError(f"history depth must be >= 1, got {self.depth}")
        if not self.discovery_period_s > 0:
            raise ConfigError(f"discovery period must be > 0 s, got {self.discovery_period_s}")

    @property
    def absolute_topics(self) -> tuple[str, ...]:
        """Topic names with a leading slash (``odom`` -> ``/odom``)."""
        return tuple(dict.fromkeys(t if t.startswith("/") else f"/{t}" for t in self.topics))


@dataclass
class RecordResult:
    """What a recording holds: messages per topic, topics never seen, write errors, wall time."""

    path: str
    counts: dict[str, int]
    types: dict[str, str]
    never_seen: list[str]
    errors: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    def summary(self) -> str:
        """Human-readable summary."""
        width = max((len(t) for t in self.counts), default=5)
        lines = [f"  {t:<{width}}  {n:>7d} messages  {self.types[t]}" for t, n in sorted(self.counts.items())]
        lines.append(f"recorded {sum(self.counts.values())} messages in {self.wall_s:.3f} s to {self.path}")
        if self.never_seen:
            lines.append(f"warning: never published: {self.never_seen}")
        for error in self.errors[:10]:
            lines.append(f"warning: {error}")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        """Summary as a JSON-ready dict."""
        return {
            "path": self.path,
            "counts": self.counts,
            "types": self.types,
            "never_seen": self.never_seen,
            "errors": self.errors,
            "wall_s": self.wall_s,
        }


class Recorder:
    """Subscribes the requested topics on ``node`` as they appear and writes raw CDR into ``writer``.

    Graph polling runs in a node timer, so whichever executor spins ``node`` drives the recorder.
    :meth:`close` destroys the timer and subscriptions (the caller then closes the writer).
    """

    def __init__(self, node: Any, writer: BagWriter, options: RecordOptions) -> None:
        self.node = node
        self.writer = writer
        self.options = options
        self.topics = options.absolute_topics
        self._subscriptions: dict[str, Any] = {}
        self._skipped: dict[str, str] = {}
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self._closed = False
        self._timer = node.create_timer(options.discovery_period_s, self.poll_graph)
        self.poll_graph()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def subscribed(self) -> dict[str, str]:
        """{topic: msgtype} subscribed so far."""
        return self.writer.topics

    def _subscription_qos(self, offered: list[Any]) -> Any:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        if self.options.qos == "reliable":
            reliable = True
        elif self.options.qos == "best_effort":
            reliable = False
        else:
            reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
        latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.options.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )

    def poll_graph(self) -> None:
        """Subscribe every requested topic that now has a publisher (called by the node timer)."""
        with self._lock:
            if self._closed:
                return
            pending = [t for t in self.topics if t not in self._subscriptions and t not in self._skipped]
            if not pending:
                return
            known = dict(self.node.get_topic_names_and_types())
            for topic in pending:
                types = known.get(topic)
                if not types:
                    continue
                offered = [info.qos_profile for info in self.node.get_publishers_info_by_topic(topic)]
                if not offered:
                    continue  # only subscribers so far: wait for a publisher to learn its QoS
                if len(types) > 1:
                    self._skip(topic, f"{topic} is published with several types {types}; not recorded")
                    continue
                try:
                    cls = message_class(types[0])
                    self.writer.add_topic(topic, types[0], qos=offered)
                except BagError as err:
                    self._skip(topic, str(err))
                    continue
                self._subscriptions[topic] = self.node.create_subscription(
                    cls, topic, self._writer_callback(topic), self._subscription_qos(offered), raw=True
                )
                self.node.get_logger().info(f"recording {topic} ({types[0]})")

    def _skip(self, topic: str, reason: str) -> None:
        self._skipped[topic] = reason
        self.errors.append(reason)
        self.node.get_logger().error(reason)

    def _writer_callback(self, topic: str) -> Any:
        clock = self.node.get_clock()

        def write(raw: bytes) -> None:
            try:
                self.writer.write_raw(topic, clock.now().nanoseconds, raw)
            except BagError as err:  # e.g. a message racing the shutdown; never crash the executor
                if len(self.errors) < 100:
                    self.errors.append(str(err))

        return write

    def close(self) -> None:
        """Stop polling and destroy the subscriptions (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self.node.destroy_timer(self._timer)
            for subscription in self._subscriptions.values():
                self.node.destroy_subscription(subscription)
            self._subscriptions.clear()

    def result(self, wall_s: float = 0.0) -> RecordResult:
        """Counts so far (plus the topics never seen)."""
        return RecordResult(
            path=str(self.writer.path),
            counts=self.writer.message_counts,
            types=self.writer.topics,
            never_seen=[t for t in self.topics if t not in self.writer.topics and t not in self._skipped],
            errors=list(self.errors),
            wall_s=wall_s,
        )


def record(
    node: Any,
    out: str | Path,
    options: RecordOptions,
    *,
    storage: str = "sqlite3",
    duration_s: float = 0.0,
    stop: threading.Event | None = None,
) -> RecordResult:
    """Record into a new bag at ``out`` spinning ``node`` in an own executor until ``stop`` or duration."""
    from rclpy.executors import SingleThreadedExecutor

    if duration_s < 0:
        raise ConfigError(f"duration must be >= 0 s (0 = until stopped), got {duration_s}")
    stop = stop or threading.Event()
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    started = time.monotonic()
    try:
        with BagWriter(out, storage=storage) as writer:
            with Recorder(node, writer, options) as recorder:
                deadline = started + duration_s if duration_s > 0 else None
                while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                    executor.spin_once(timeout_sec=0.05)
            return recorder.result(time.monotonic() - started)
    finally:
        executor.remove_node(node)
        executor.shutdown()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the record options on ``parser`` (used by the umbrella CLI too)."""
    parser.add_argument("--out", "-o", type=Path, required=True, metavar="DIR", help="new rosbag2 directory")
    parser.add_argument("--topics", nargs="*", required=True, metavar="TOPIC", help="topics to record")
    parser.add_argument("--storage", choices=STORAGES, default="sqlite3", help="storage plugin (default sqlite3)")
    parser.add_argument("--duration", type=float, default=0.0, metavar="S",
                        help="stop after S seconds (default: until SIGINT/SIGTERM)")
    parser.add_argument("--qos", choices=("auto", "reliable", "best_effort"), default="auto",
                        help="subscription reliability (default: follow the publishers' offered QoS)")
    parser.add_argument("--depth", type=int, default=1000, help="subscription history depth (default 1000)")
    parser.add_argument("--summary-json", type=Path, default=None, metavar="FILE",
                        help="also write the summary as JSON to FILE")


def run(args: argparse.Namespace) -> int:
    """Record from parsed arguments; 0 on success, 2 on bad options or an unwritable output."""
    try:
        options = RecordOptions(topics=tuple(args.topics), qos=args.qos, depth=args.depth)
        if args.duration < 0:
            raise ConfigError(f"duration must be >= 0 s, got {args.duration}")
        if Path(args.out).exists():
            raise BagError(f"{args.out} exists already; a recording is never overwritten")
        stop = threading.Event()
        with stop_on_signals(stop), ros_node("weedseg_record") as node:
            result = record(node, args.out, options, storage=args.storage, duration_s=args.duration, stop=stop)
    except WeedsegError as err:
        print(f"record: error: {err}", file=sys.stderr)
        return 2
    return report(result, args.summary_json)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``record``."""
    return console_main("record", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
