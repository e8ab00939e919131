"""``weedseg_ros replay DIR``: publish a rosbag2 recording with its original timing and offered QoS.

Every message is published as the raw CDR bytes stored in the recording (rclpy ``Publisher.publish``
accepts serialised ``bytes``), so nothing is decoded or re-encoded.  Publication times are scheduled
against one start instant (``start + (stamp - first_stamp) / rate``), so a late message never shifts the
ones after it and the replay does not drift.  Each topic is offered the QoS it was recorded with
(reliability / durability, see :func:`weedseg_ros.bag.qos.replay_qos`) with a deep history, so bursts are not
dropped from the writer queue; reliable topics are waited on until acknowledged before exiting.

In-process use (the demo)::

    with BagReader(path) as reader:
        result = Replayer(node, reader, ReplayOptions(rate=2.0, clock=True)).run(stop_event)
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from weedseg_ros.bag.reader import BagMessage, BagReader
from weedseg_ros.bag.types import message_class
from weedseg_ros.errors import BagError, ConfigError, WeedsegError
from weedseg_ros.graph import absolute
from weedseg_ros.msgs.time import NS_PER_SEC
from weedseg_ros.tools.cli import console_main, in_namespace, parse_remaps
from weedseg_ros.tools.ros_process import ros_node, spinning, stop_on_signals

__all__ = [
    "ReplayOptions",
    "ReplayResult",
    "Replayer",
    "add_arguments",
    "main",
    "parse_remaps",
    "parse_wait_topics",
    "replay_bag",
    "run",
]

CLOCK_TOPIC = "/clock"


@dataclass(frozen=True)
class ReplayOptions:
    """How to replay; every field matches a command-line option of ``weedseg_ros replay``."""

    rate: float = 1.0
    loop: bool = False
    max_loops: int = 0  # 0 = no limit (only meaningful with loop)
    clock: bool = False
    clock_rate: float = 40.0  # with clock: also tick /clock at this wall rate between messages (0: only at them)
    topics: tuple[str, ...] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    namespace: str = "/"  # recorded topics are published under it (remap targets as given)
    start_offset_s: float = 0.0
    qos_override: str | None = None  # "reliable" | "best_effort"
    depth: int = 1000
    wait_for_subscribers_s: float = 0.0
    wait_topics: dict[str, int] = field(default_factory=dict)  # output topic -> subscribers to wait for
    settle_s: float = 0.5
    ack_timeout_s: float = 5.0
    linger_s: float = 0.3

    def __post_init__(self) -> None:
        if not self.rate > 0 or self.rate != self.rate:
            raise ConfigError(f"rate must be > 0, got {self.rate}")
        if self.start_offset_s < 0:
            raise ConfigError(f"start offset must be >= 0 s, got {self.start_offset_s}")
        if self.qos_override not in (None, "reliable", "best_effort"):
            raise ConfigError(f"qos override must be 'reliable' or 'best_effort', got {self.qos_override!r}")
        if self.depth < 1:
            raise ConfigError(f"history depth must be >= 1, got {self.depth}")
        if self.max_loops < 0:
            raise ConfigError(f"max loops must be >= 0, got {self.max_loops}")
        if not 0.0 <= self.clock_rate <= 1000.0:
            raise ConfigError(f"clock rate must be in [0, 1000] Hz, got {self.clock_rate}")
        if self.wait_topics and not self.wait_for_subscribers_s > 0:
            raise ConfigError("--wait-topic needs --wait-for-subscribers SECONDS (how long to wait)")
        if bad := {t: n for t, n in self.wait_topics.items() if isinstance(n, bool) or not isinstance(n, int) or n < 1}:
            raise ConfigError(f"subscribers to wait for must be integers >= 1, got {bad}")
        for name in ("wait_for_subscribers_s", "settle_s", "ack_timeout_s", "linger_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")


@dataclass
class ReplayResult:
    """What a replay did: messages per (output) topic, recording span covered, wall time taken."""

    counts: dict[str, int]
    clock_messages: int
    loops: int
    bag_span_s: float
    wall_s: float
    max_lateness_s: float
    matched: dict[str, int]
    unacknowledged: list[str]
    interrupted: bool
    #: per output topic: the weedseg subscriptions whose /diagnostics reported the replay's publisher matched
    #: before the first message (their own side of discovery); empty when none reported
    readers: dict[str, int] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        """Total data messages published (without /clock)."""
        return sum(self.counts.values())

    @property
    def achieved_rate(self) -> float:
        """Recording time replayed per wall second (the effective --rate)."""
        return self.bag_span_s / self.wall_s if self.wall_s > 0 else 0.0

    def summary(self) -> str:
        """Human-readable summary: messages per topic, durations, achieved rate."""
        width = max((len(t) for t in self.counts), default=5)
        lines = [f"  {topic:<{width}}  {count:>7d} messages" for topic, count in sorted(self.counts.items())]
        if self.clock_messages:
            lines.append(f"  {CLOCK_TOPIC:<{width}}  {self.clock_messages:>7d} messages")
        lines.append(
            f"replayed {self.messages} messages in {self.loops} loop(s): recording span {self.bag_span_s:.3f} s, "
            f"wall {self.wall_s:.3f} s, achieved rate {self.achieved_rate:.3f}, "
            f"max lateness {1000 * self.max_lateness_s:.1f} ms"
            + (" (interrupted)" if self.interrupted else "")
        )
        if self.readers:
            lines.append(f"weedseg subscriptions that saw the publishers before the start: {self.readers}")
        if self.unacknowledged:
            lines.append(f"warning: not acknowledged by every reliable subscriber: {self.unacknowledged}")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        """Summary as a JSON-ready dict (``--summary-json``)."""
        data = asdict(self)
        data["messages"] = self.messages
        data["achieved_rate"] = self.achieved_rate
        return data


def parse_wait_topics(items: Sequence[str]) -> dict[str, int]:
    """``["/a", "/b=2", ...]`` -> ``{"/a": 1, "/b": 2}`` (subscribers to wait for); ConfigError on anything else."""
    wanted: dict[str, int] = {}
    for item in items:
        topic, sep, count = item.partition("=")
        if not topic.startswith("/") or (sep and not (count.isdigit() and int(count) >= 1)):
            raise ConfigError(f"--wait-topic {item!r} must look like /topic or /topic=N (N >= 1 subscribers)")
        wanted[topic] = int(count) if sep else 1
    return wanted


class _GraphReaders:
    """The weedseg nodes' own side of discovery: per input topic, the ``publishers <topic>`` count each node's
    ``/diagnostics`` status reports, from the statuses that arrived after this was created."""

    PREFIX = "publishers "

    def __init__(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile

        self.node = node
        self.since = time.monotonic()
        self._lock = threading.Lock()
        self._counts: dict[str, dict[str, int]] = {}  # status name -> {topic: matched publishers}
        self._subscription = node.create_subscription(DiagnosticArray, absolute("diagnostics"), self._on_status,
                                                      QoSProfile(depth=100))

    def _on_status(self, msg: Any) -> None:
        for status in msg.status:
            counts = {kv.key[len(self.PREFIX):]: int(kv.value) for kv in status.values
                      if kv.key.startswith(self.PREFIX) and kv.value.isdigit()}
            with self._lock:
                self._counts[status.name] = counts

    def view(self) -> tuple[dict[str, int], dict[str, int]]:
        """``(reporting, seeing)``: per topic, the nodes that report it, and those reporting >= 1 publisher."""
        with self._lock:
            counts = list(self._counts.values())
        reporting: dict[str, int] = {}
        seeing: dict[str, int] = {}
        for by_topic in counts:
            for topic, n in by_topic.items():
                reporting[topic] = reporting.get(topic, 0) + 1
                seeing[topic] = seeing.get(topic, 0) + (n > 0)
        return reporting, seeing

    def close(self) -> None:
        self.node.destroy_subscription(self._subscription)


class Replayer:
    """Publishes a recording through ``node``.

    Publishers are created in the constructor (so subscribers can match before :meth:`run`) and destroyed
    by :meth:`close`.  ``run`` may be called from any thread and stops early when ``stop`` is set.  With
    ``wait_for_subscribers_s`` the replay also listens to ``/diagnostics`` (if someone spins ``node``) to
    start only once the weedseg nodes report the replay's publishers matched on their side too.
    """

    #: how long to wait for a weedseg node's status to report a waited-on topic before taking its
    #: subscribers for nodes without weedseg diagnostics (three periods of the default diagnostics.period)
    READERS_GRACE_S = 3.0

    def __init__(self, node: Any, reader: BagReader, options: ReplayOptions | None = None) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.node = node
        self.reader = reader
        self.options = options or ReplayOptions()
        selected = reader.select_topics(self.options.topics)
        #: topics left out because their message type is not installed (only without an explicit --topics,
        #: as ros2 bag play does; a topic asked for by name must be replayable)
        self.skipped: dict[str, str] = {}
        if self.options.topics is None:
            for topic in selected:
                try:
                    message_class(reader.topics[topic])
                except BagError as err:
                    self.skipped[topic] = str(err)
            if self.skipped:
                node.get_logger().warning(f"not replaying {sorted(self.skipped)}: {'; '.join(self.skipped.values())}")
        self.topics = [t for t in selected if t not in self.skipped]
        if not self.topics:
            raise BagError(f"no topic of {reader.path} can be replayed: {'; '.join(self.skipped.values())}")
        if reader.message_count == 0 or not any(reader.message_counts[t] for t in self.topics):
            raise BagError(f"recording {reader.path} holds no messages on {self.topics}")
        if unknown := sorted(set(self.options.remap) - set(reader.topics)):
            raise BagError(f"remapped topics {unknown} are not in {reader.path}")
        # --namespace prefixes the recorded names; a --remap target is taken as given (absolute, as in ROS)
        self.output = {t: self.options.remap[t] if t in self.options.remap else in_namespace(t, self.options.namespace)
                       for t in self.topics}
        if len(set(self.output.values())) != len(self.output):
            raise ConfigError(f"remapping makes several topics publish on one name: {self.output}")
        if absent := sorted(set(self.options.wait_topics) - set(self.output.values())):
            raise ConfigError(f"--wait-topic names topics that are not replayed: {absent}")
        self.start_ns = reader.start_ns + int(round(self.options.start_offset_s * NS_PER_SEC))
        if self.start_ns > reader.end_ns:
            raise BagError(
                f"start offset {self.options.start_offset_s} s is past the end of {reader.path} "
                f"({reader.duration_ns / NS_PER_SEC:.3f} s long)"
            )
        self._publishers: dict[str, Any] = {}
        self._clock_publisher: Any = None
        self._readers: _GraphReaders | None = None
        try:
            if self.options.wait_for_subscribers_s > 0:
                self._readers = _GraphReaders(node)
            for topic in self.topics:
                cls = message_class(reader.topics[topic])
                recorded = reader.qos[topic]
                reliability = recorded.reliability
                if self.options.qos_override == "reliable":
                    reliability = ReliabilityPolicy.RELIABLE
                elif self.options.qos_override == "best_effort":
                    reliability = ReliabilityPolicy.BEST_EFFORT
                profile = QoSProfile(
                    history=recorded.history,
                    depth=self.options.depth,
                    reliability=reliability,
                    durability=recorded.durability,
                )
                self._publishers[topic] = node.create_publisher(cls, self.output[topic], profile)
            if self.options.clock:
                from rosgraph_msgs.msg import Clock

                self._clock_publisher = node.create_publisher(
                    Clock, CLOCK_TOPIC, QoSProfile(depth=self.options.depth, reliability=ReliabilityPolicy.RELIABLE)
                )
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Destroy the publishers (idempotent)."""
        if self._readers is not None:
            self._readers.close()
            self._readers = None
        for publisher in self._publishers.values():
            self.node.destroy_publisher(publisher)
        self._publishers.clear()
        if self._clock_publisher is not None:
            self.node.destroy_publisher(self._clock_publisher)
            self._clock_publisher = None

    def __enter__(self) -> Replayer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def matched_subscribers(self) -> dict[str, int]:
        """{output topic: subscriptions currently matched}."""
        return {self.output[t]: p.get_subscription_count() for t, p in self._publishers.items()}

    def wait_for_subscribers(self, timeout_s: float, stop: threading.Event) -> bool:
        """Wait (bounded) until every waited-on topic has its matched subscribers; then let discovery settle.

        Without ``wait_topics``: one subscriber on every topic.  A topic that several nodes subscribe needs its
        count (``/odom=2``): seeing the first subscriber match says nothing of the others.

        Matching is seen from the publisher's side first.  A subscriber that has not yet discovered the
        publisher on its side discards the best-effort messages it gets as unknown-writer data, so the wait
        goes on until the weedseg nodes' ``/diagnostics`` report the publishers matched (``publishers <topic>``:
        as many nodes as subscribers are waited for, or every node reporting the topic); a topic no weedseg
        node reports within :attr:`READERS_GRACE_S` (subscribers without weedseg diagnostics, or ``node`` not
        spun) is not waited on so, nor any topic while no node publishes ``/diagnostics``.  The extra
        ``settle_s`` follows.
        """
        wanted = self._wanted()
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            if all(self._publishers[t].get_subscription_count() >= n for t, n in wanted.items()):
                break
            if time.monotonic() >= deadline:
                return False
            stop.wait(0.02)
        else:
            return False
        while not stop.is_set() and self.readers_pending(wanted):
            if time.monotonic() >= deadline:
                return False
            stop.wait(0.05)
        stop.wait(self.options.settle_s)
        return True

    def _wanted(self) -> dict[str, int]:
        """Subscribers to wait for per recorded topic (``wait_topics`` by output name, else one on each)."""
        return {t: self.options.wait_topics.get(self.output[t], 0) if self.options.wait_topics else 1
                for t in self.topics}

    def readers_pending(self, wanted: dict[str, int] | None = None) -> list[str]:
        """The output topics whose weedseg subscribers have not yet reported the replay's publisher (see
        :meth:`wait_for_subscribers`; ``wanted``: subscribers per recorded topic, default :meth:`_wanted`)."""
        if self._readers is None:
            return []
        wanted = wanted if wanted is not None else self._wanted()
        reporting, seeing = self._readers.view()
        if not reporting and self.node.count_publishers(absolute("diagnostics")) == 0:
            return []  # no node publishes diagnostics: the subscribers are not weedseg nodes
        grace_over = time.monotonic() - self._readers.since >= self.READERS_GRACE_S
        pending = []
        for topic, n in wanted.items():
            name = self.output[topic]
            if n == 0 or (grace_over and reporting.get(name, 0) == 0):
                continue
            if seeing.get(name, 0) < min(n, reporting.get(name, 0)) or (reporting.get(name, 0) < n and not grace_over):
                pending.append(name)
        return pending

    def graph_readers(self) -> dict[str, int]:
        """{output topic: weedseg subscriptions reporting the replay's publisher matched} (empty without them)."""
        if self._readers is None:
            return {}
        _, seeing = self._readers.view()
        return {name: seeing[name] for name in self.output.values() if seeing.get(name)}

    def _tick_clock(self, loop_start: float, loop_first: int, due: float,
                    stop: threading.Event) -> tuple[int, bool]:
        """Wait until ``due`` (wall, monotonic); with ``--clock`` publish /clock every 1/clock_rate meanwhile,
        at the recording time the schedule has reached (so use_sim_time timers run through gaps).  Returns
        (ticks published, whether ``stop`` was set)."""
        from rosgraph_msgs.msg import Clock

        from weedseg_ros.msgs.time import ns_to_stamp

        rate_hz = self.options.clock_rate if self._clock_publisher is not None else 0.0
        period = 1.0 / rate_hz if rate_hz > 0 else math.inf
        ticks = 0
        while True:
            remaining = due - time.monotonic()
            if remaining <= 0:
                return ticks, False
            if stop.wait(min(period, remaining)):
                return ticks, True
            now = time.monotonic()
            if rate_hz > 0 and now < due:
                clock = Clock()
                clock.clock = ns_to_stamp(loop_first + int((now - loop_start) * self.options.rate * NS_PER_SEC))
                self._clock_publisher.publish(clock)
                ticks += 1

    def run(
        self,
        stop: threading.Event | None = None,
        on_publish: Callable[[BagMessage], None] | None = None,
    ) -> ReplayResult:
        """Publish the recording (once, or looping), then wait for reliable acknowledgements."""
        from rosgraph_msgs.msg import Clock

        from weedseg_ros.msgs.time import ns_to_stamp

        stop = stop or threading.Event()
        options = self.options
        matched: dict[str, int] = {}
        if options.wait_for_subscribers_s > 0:
            if not self.wait_for_subscribers(options.wait_for_subscribers_s, stop):
                matched = self.matched_subscribers()
                wanted = self.options.wait_topics or dict.fromkeys(matched, 1)
                missing = {t: f"{matched[t]}/{n}" for t, n in wanted.items() if matched[t] < n}
                if missing:
                    self.node.get_logger().warning(f"starting before all subscribers matched (matched/wanted): {missing}")
                else:
                    self.node.get_logger().warning(
                        f"starting before the weedseg nodes reported the replay's publishers on {self.readers_pending()} "
                        "matched on their side: their first best-effort messages may be lost")
        matched = self.matched_subscribers()
        readers = self.graph_readers()
        if options.wait_for_subscribers_s <= 0 and (unmatched := sorted(t for t, n in matched.items() if n == 0)):
            self.node.get_logger().warning(
                f"no subscriber matched yet on {unmatched}: what is published before discovery completes (even to "
                "nodes already running) is lost; --wait-for-subscribers SECONDS waits for them")
        counts = {self.output[t]: 0 for t in self.topics}
        clock_messages = 0
        loops = 0
        max_lateness = 0.0
        last_stamp: int | None = None
        span_ns = 0
        wall_start = time.monotonic()
        while not stop.is_set():
            loop_start = time.monotonic()
            loop_first: int | None = None
            last_stamp = None
            for message in self.reader.messages(self.topics, start_ns=self.start_ns):
                if loop_first is None:  # the schedule starts at the first message read (opening may take time)
                    loop_first, loop_start = message.stamp_ns, time.monotonic()
                due = loop_start + (message.stamp_ns - loop_first) / NS_PER_SEC / options.rate
                delay = due - time.monotonic()
                if delay > 0:
                    ticks, stopped = self._tick_clock(loop_start, loop_first, due, stop)
                    clock_messages += ticks
                    if stopped:
                        break
                max_lateness = max(max_lateness, time.monotonic() - due)
                if self._clock_publisher is not None:
                    clock = Clock()
                    clock.clock = ns_to_stamp(message.stamp_ns)
                    self._clock_publisher.publish(clock)
                    clock_messages += 1
                self._publishers[message.topic].publish(message.raw)
                counts[self.output[message.topic]] += 1
                if on_publish is not None:
                    on_publish(message)
                last_stamp = message.stamp_ns
            if loop_first is None and not stop.is_set():
                raise BagError(f"no message of {self.topics} at or after the start offset "
                               f"{options.start_offset_s} s of {self.reader.path}")
            if loop_first is not None and last_stamp is not None:
                span_ns += last_stamp - loop_first
            if stop.is_set():
                break
            loops += 1
            if not options.loop or (options.max_loops and loops >= options.max_loops):
                break
            if last_stamp == loop_first and stop.wait(1.0 / options.rate):  # a zero-span loop: one pass per second
                break
        wall_s = time.monotonic() - wall_start
        unacknowledged = self._wait_for_acknowledgements()
        if options.linger_s > 0:
            time.sleep(options.linger_s)  # let best-effort data leave the transport before teardown
        return ReplayResult(
            counts=counts,
            clock_messages=clock_messages,
            loops=loops,
            bag_span_s=span_ns / NS_PER_SEC,
            wall_s=wall_s,
            max_lateness_s=max_lateness,
            matched=matched,
            unacknowledged=unacknowledged,
            interrupted=stop.is_set(),
            readers=readers,
        )

    def _wait_for_acknowledgements(self) -> list[str]:
        """Output topics whose reliable subscribers did not acknowledge everything within the timeout."""
        from rclpy.duration import Duration
        from rclpy.qos import ReliabilityPolicy

        publishers = list(self._publishers.items())
        if self._clock_publisher is not None:
            publishers.append((CLOCK_TOPIC, self._clock_publisher))
        deadline = time.monotonic() + self.options.ack_timeout_s
        missing = []
        for topic, publisher in publishers:
            if publisher.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            remaining = max(deadline - time.monotonic(), 0.0)
            if not publisher.wait_for_all_acked(Duration(nanoseconds=int(remaining * NS_PER_SEC))):
                missing.append(self.output.get(topic, topic))
        return missing


def replay_bag(node: Any, reader: BagReader, options: ReplayOptions | None = None,
               stop: threading.Event | None = None) -> ReplayResult:
    """Replay ``reader`` through ``node`` in-process (creates and destroys the publishers)."""
    with Replayer(node, reader, options) as replayer:
        return replayer.run(stop)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the replay options on ``parser`` (used by the umbrella CLI too)."""
    parser.add_argument("bag", type=Path, metavar="DIR", help="rosbag2 directory (sqlite3 or mcap)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1.0)")
    parser.add_argument("--loop", action="store_true", help="replay again and again until interrupted")
    parser.add_argument("--max-loops", type=int, default=0, help="with --loop: stop after this many loops")
    parser.add_argument("--clock", action="store_true",
                        help="publish /clock (use_sim_time): at every message stamp and, between messages, "
                             "ticking at --clock-rate")
    parser.add_argument("--clock-rate", type=float, default=40.0, metavar="HZ",
                        help="with --clock: /clock ticks per wall second between messages (default 40, as ros2 bag "
                             "play; 0: only at the message stamps)")
    parser.add_argument("--topics", nargs="*", default=None, metavar="TOPIC", help="replay only these topics")
    parser.add_argument("--remap", nargs="*", default=[], metavar="FROM:=TO", help="publish FROM under the name TO")
    parser.add_argument("--namespace", default="/", metavar="NS",
                        help=f"publish the recorded topics under NS: {absolute('lidar_points')} as "
                             f"{absolute('lidar_points', '/NS')} for a graph started with __ns:=/NS (a --remap target "
                             "is used as given)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of the recording")
    parser.add_argument("--qos-override", choices=("reliable", "best_effort"), default=None,
                        help="offer this reliability instead of the recorded one")
    parser.add_argument("--depth", type=int, default=1000, help="publisher history depth (default 1000)")
    parser.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                        help="wait up to S seconds for every topic (or each --wait-topic) to have a subscriber")
    parser.add_argument("--wait-topic", nargs="*", default=[], metavar="TOPIC",
                        help="with --wait-for-subscribers: wait only for these (output) topics; TOPIC=N waits for "
                             "N subscribers (a topic several nodes subscribe)")
    parser.add_argument("--settle", type=float, default=0.5, metavar="S",
                        help="pause after subscribers matched, for discovery to complete (default 0.5)")
    parser.add_argument("--ack-timeout", type=float, default=5.0, metavar="S",
                        help="at the end, wait up to S seconds for reliable subscribers to acknowledge")
    parser.add_argument("--summary-json", type=Path, default=None, metavar="FILE",
                        help="also write the summary as JSON to FILE")


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    """ReplayOptions from parsed command-line arguments (ConfigError on bad values)."""
    return ReplayOptions(
        rate=args.rate,
        loop=args.loop,
        max_loops=args.max_loops,
        clock=args.clock,
        clock_rate=args.clock_rate,
        topics=None if args.topics is None else tuple(args.topics),
        remap=parse_remaps(args.remap),
        namespace=args.namespace,
        start_offset_s=args.start_offset,
        qos_override=args.qos_override,
        depth=args.depth,
        wait_for_subscribers_s=args.wait_for_subscribers,
        wait_topics=parse_wait_topics(args.wait_topic),
        settle_s=args.settle,
        ack_timeout_s=args.ack_timeout,
    )


def report(result: Any, summary_json: Path | None) -> int:
    """Print a replay / record result's summary, write it as JSON to ``summary_json`` if given; returns 0."""
    print(result.summary())
    if summary_json is not None:
        summary_json.write_text(json.dumps(result.to_json(), indent=2))
    return 0


def run(args: argparse.Namespace) -> int:
    """Run a replay from parsed arguments; 0 on success, 2 on a bad recording or option."""
    try:
        options = options_from_args(args)
        stop = threading.Event()
        with BagReader(args.bag) as reader, stop_on_signals(stop):
            # Validate topics/types before touching DDS, so bad input fails fast with a clear message (without
            # --topics, topics of types that are not installed are skipped with a warning instead).
            for topic in reader.select_topics(options.topics) if options.topics is not None else ():
                message_class(reader.topics[topic])
            with ros_node("weedseg_replay") as node, spinning(node), Replayer(node, reader, options) as replayer:
                result = replayer.run(stop)
    except WeedsegError as err:
        print(f"replay: error: {err}", file=sys.stderr)
        return 2
    return report(result, args.summary_json)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``replay``."""
    return console_main("replay", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
