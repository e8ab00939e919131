"""The probe: an rclpy node in the checking process that publishes into the graph and listens to its outputs and
diagnostics; the graph running with a probe; replays from the probe."""

from __future__ import annotations

import threading
import time
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from weedseg_ros.graph import absolute
from weedseg_ros.tools.graph import NodeProcesses
from weedseg_ros.tools.longday.drive import Drive, node_processes
from weedseg_ros.tools.longday.inputs import GRAPH_INPUT_OF, INPUT_TOPICS, WAIT_TOPICS


@dataclass
class Probe:
    """An rclpy node in this process: header stamps (and arrival times) of the graph's outputs, the newest
    ``/diagnostics`` status of every node, and the history of their levels."""

    outputs: tuple[str, ...] = (absolute("integrated"), absolute("classified"))
    stamps: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    status: dict[str, dict[str, str]] = field(default_factory=dict)
    levels: list[tuple[float, str, int, str]] = field(default_factory=list)  # (wall, node, level, message)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def start(self) -> Probe:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        from weedseg_ros.dds import use_package_dds_profile
        from weedseg_ros.tools.ros_process import spinning

        use_package_dds_profile()
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node("weedseg_longday_probe", context=self.context)
        reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        for topic in self.outputs:
            self.stamps[topic] = []
            self.node.create_subscription(PointCloud2, topic, self._on_output(topic), reliable, raw=True)
        self.node.create_subscription(DiagnosticArray, absolute("diagnostics"), self._on_diagnostics, QoSProfile(depth=100))
        self._background = ExitStack()
        self._background.enter_context(spinning(self.node))
        return self

    def _on_output(self, topic: str) -> Callable[[bytes], None]:
        def callback(raw: bytes) -> None:
            # header.stamp is the first field of a PointCloud2: after the 4-byte CDR encapsulation header
            sec, nanosec = np.frombuffer(raw, dtype="<i4", count=2, offset=4)
            with self.lock:
                self.stamps[topic].append((int(sec) * 1_000_000_000 + int(np.uint32(nanosec)), time.monotonic()))
        return callback

    def _on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic()
        with self.lock:
            for status in msg.status:
                name = status.name.split(": ", 1)[-1].rsplit("/", 1)[-1]
                self.status[name] = {kv.key: kv.value for kv in status.values}
                self.levels.append((now, name, int.from_bytes(status.level, "little") if isinstance(status.level, bytes)
                                    else int(status.level), status.message))

    def count(self, topic: str, lo_ns: int | None = None, hi_ns: int | None = None) -> int:
        """Distinct stamps received on ``topic`` within ``[lo_ns, hi_ns]``."""
        with self.lock:
            stamps = {s for s, _ in self.stamps[topic]}
        return sum(1 for s in stamps if (lo_ns is None or s >= lo_ns) and (hi_ns is None or s <= hi_ns))

    def total(self, topic: str) -> int:
        with self.lock:
            return len(self.stamps[topic])

    def value(self, node: str, key: str, default: float = 0.0) -> float:
        with self.lock:
            raw = self.status.get(node, {}).get(key)
        try:
            return float(raw) if raw is not None else default
        except ValueError:
            return default

    def prefixed(self, node: str, prefix: str) -> dict[str, float]:
        """``{rest: value}`` of the node's newest status values whose key starts with ``prefix``."""
        with self.lock:
            values = dict(self.status.get(node, {}))
        return {k[len(prefix):]: float(v) for k, v in values.items() if k.startswith(prefix)}

    def wait_quiet(self, topic: str, quiet_s: float, limit_s: float = 120.0) -> None:
        """Until ``topic`` received nothing for ``quiet_s`` (the graph drained)."""
        deadline = time.monotonic() + limit_s
        last, since = -1, time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - since < quiet_s:
            count = self.total(topic)
            if count != last:
                last, since = count, time.monotonic()
            time.sleep(0.1)

    def close(self) -> None:
        import rclpy

        self._background.close()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def running_graph(drive: Drive, one_process: bool = False, log_dir: Path | None = None,
                  parameters: dict[str, Any] | None = None) -> Iterator[tuple[NodeProcesses, Probe]]:
    """The graph's processes, ready, with a :class:`Probe` in this process; stopped (and the probe closed) after."""
    probe = Probe().start()
    nodes = node_processes(drive, one_process, log_dir, parameters)
    try:
        with nodes:
            nodes.wait_ready(probe.node, timeout_s=120.0)
            yield nodes, probe
    finally:
        probe.close()


def replay(probe: Probe, bag: Path, rate: float, *, seconds: float | None = None, loop: bool = False,
           stop: threading.Event | None = None, on_publish: Callable[[Any], None] | None = None,
           reliable: bool = False) -> Any:
    """Replay ``bag`` from the probe into the graph (waiting for its subscribers); stops after ``seconds``.
    ``reliable`` offers every topic reliable (else as recorded: sensor topics best effort)."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.tools.replay import ReplayOptions, Replayer

    stop = stop or threading.Event()
    timer = threading.Timer(seconds, stop.set) if seconds is not None else None
    with BagReader(bag) as reader:
        topics = tuple(t for t in INPUT_TOPICS if t in reader.topics)
        options = ReplayOptions(rate=rate, loop=loop, topics=topics, wait_for_subscribers_s=30.0,
                                wait_topics={t: WAIT_TOPICS[t] for t in topics}, settle_s=0.5, linger_s=0.2,
                                qos_override="reliable" if reliable else None)
        with Replayer(probe.node, reader, options) as replayer:
            if timer is not None:
                timer.start()
            try:
                return replayer.run(stop, on_publish=on_publish)
            finally:
                if timer is not None:
                    timer.cancel()


def replay_pass(probe: Probe, bag: Path, rate: float, lo_ns: int, hi_ns: int, quiet_s: float) -> dict[str, int]:
    """Replay ``bag`` once, reliable (for a graph run with :data:`~weedseg_ros.tools.longday.drive.EVERY_MESSAGE`);
    the distinct stamps within ``[lo_ns, hi_ns]`` each output received during the pass."""
    before = {topic: probe.total(topic) for topic in probe.outputs}
    replay(probe, bag, rate, reliable=True)
    probe.wait_quiet(probe.outputs[-1], quiet_s)
    counts = {}
    with probe.lock:
        for topic in probe.outputs:
            counts[topic] = len({s for s, _ in probe.stamps[topic][before[topic]:] if lo_ns <= s <= hi_ns})
    return counts



def input_books(probe: Probe, nodes: Sequence[str]) -> dict[str, dict[str, float]]:
    """Per node: messages received on its graph inputs, processed, dropped by reason (diagnostics totals)."""
    books = {}
    for name in nodes:
        received = probe.prefixed(name, "received since start ")
        by_input = {t: received[t] for t in GRAPH_INPUT_OF.get(name, ()) if t in received}
        books[name] = {"received": sum(by_input.values()), "received by input": by_input,
                       "processed": probe.value(name, "processed since start"),
                       **{f"drop {k}": v for k, v in probe.prefixed(name, "drops ").items()}}
    return books

