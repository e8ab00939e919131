"""A long day in the field, as scripted checks over DDS: clock jumps, shutdown, fuzz, overload, soak.

``python -m weedseg_ros.tools.longday CHECK [--out DIR] [...]`` (``make soak`` runs them all at full size)
simulates a short drive and trains a small model once (kept in ``--out``), starts the graph as node processes
(the five of ``ros2 launch``, or ``weedseg_all``) and drives it through one ordeal, printing its figures and
exiting 1 if a goal is missed.  The tests (``test/test_longday.py``) run the same checks smaller.

Checks (each returns a dict of figures with ``ok``):

* ``clock-jump``: the drive, then a stream of the same messages stamped ~1.7e9 s earlier, then the drive
  again (a forward jump), then a stream stamped later (the drive after it is a backward jump): scans of each
  valid pass that come out of the graph, against the first pass.
* ``shutdown``: SIGINT / SIGTERM to ``weedseg_all`` and to each node process, repeatedly, under traffic:
  exit codes, tracebacks in stderr, seconds to exit.
* ``fuzz``: malformed messages of every input type published into the running graph, then the valid drive:
  processes alive, every fuzz message each node received dropped with a reason (none processed, none an
  ``internal_error``), the valid drive's scans against a pass before the fuzz.
* ``overload``: the drive looped at 3x for a while: processes alive, resident memory against the value after
  the first loop, skipped inputs by reason, then seconds until the graph is back at full rate at 1x.
* ``soak``: the drive looped at 1x: memory slope per process [MiB/min], the stages' queue lengths (from
  ``/diagnostics``) first and last, diagnostics levels outside the loop points.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from weedseg_ros.tools.graph import ALL_IN_ONE, GRAPH_NODES, NodeProcesses

__all__ = ["Drive", "prepare_drive", "Probe", "running_graph", "check_shutdown", "main"]

REPO = Path(__file__).resolve().parents[2]
INPUT_TOPICS = ("/lidar/points", "/odom", "/camera/image_raw", "/camera/camera_info")
WAIT_TOPICS = {"/lidar/points": 1, "/odom": 2, "/camera/image_raw": 1, "/camera/camera_info": 1}
LIDAR = "/lidar/points"
#: Environment of the node processes: one BLAS thread each (the machine has few cores).
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


# -- the drive and its model ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Drive:
    """A simulated drive (rosbag2 with calibration.yaml) and a model trained on it with the nodes' features."""

    bag: Path
    model: Path
    scan_stamps: tuple[int, ...]  # header stamps of the drive's scans, in order
    params: tuple[Path, ...]

    @property
    def span_s(self) -> float:
        return (self.scan_stamps[-1] - self.scan_stamps[0]) / 1e9


def prepare_drive(out: Path, seconds: float = 3.0, seed: int = 7) -> Drive:
    """The drive and model in ``out`` (made once, reused while present)."""
    from weedseg_ros.bag import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns

    out.mkdir(parents=True, exist_ok=True)
    bag = out / f"drive_{seconds:g}s_{seed}"
    model = out / f"model_{seconds:g}s_{seed}.npz"
    if not (bag / "metadata.yaml").exists():
        from weedseg_ros.sim.config import sim_config
        from weedseg_ros.sim.recording import simulate_recording

        if bag.exists():
            import shutil

            shutil.rmtree(bag)
        simulate_recording(sim_config("boxwood", "vlp16", seconds=seconds, seed=seed, day=2), bag, progress=False)
    if not model.exists():
        from weedseg_ros.core.features import FeatureConfig
        from weedseg_ros.core.model_file import save_model
        from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files
        from weedseg_ros.tools.training import train_model

        config = GraphParameters.from_files(recording_param_files(bag)).config("feature_extractor", FeatureConfig)
        table = load_feature_table([bag], config, max_points_per_frame=600)
        trained = train_model(table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0,
                              max_points=3000)
        save_model(model, trained)
    with BagReader(bag) as reader:
        stamps = tuple(stamp_to_ns(reader.decode(m).header.stamp) for m in reader.messages([LIDAR]))
    return Drive(bag, model, stamps, (REPO / "config" / "weedseg.yaml", bag / "calibration.yaml"))


def node_processes(drive: Drive, one_process: bool, log_dir: Path | None = None) -> NodeProcesses:
    """The graph with the drive's model: the five node processes, or ``weedseg_all``."""
    if one_process:
        names = [ALL_IN_ONE[0]]
        parameters = {ALL_IN_ONE[0]: {f"{n}:model_path": str(drive.model) for n in ("feature_extractor", "classifier")}}
    else:
        names = [name for name, _ in GRAPH_NODES]
        parameters = {n: {"model_path": str(drive.model)} for n in ("feature_extractor", "classifier")}
    return NodeProcesses(names, drive.params, node_parameters=parameters, env=NODE_ENV, log_dir=log_dir)


# -- the probe: publishes into the graph, listens to its outputs and diagnostics ----------------------------
@dataclass
class Probe:
    """An rclpy node in this process: header stamps (and arrival times) of the graph's outputs, the newest
    ``/diagnostics`` status of every node, and the history of their levels."""

    outputs: tuple[str, ...] = ("/weedseg/integrated", "/weedseg/classified")
    stamps: dict[str, list[tuple[int, float]]] = field(default_factory=dict)
    status: dict[str, dict[str, str]] = field(default_factory=dict)
    levels: list[tuple[float, str, int, str]] = field(default_factory=list)  # (wall, node, level, message)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def start(self) -> Probe:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        from weedseg_ros.dds import use_package_dds_profile

        use_package_dds_profile()
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node("weedseg_longday_probe", context=self.context)
        reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        for topic in self.outputs:
            self.stamps[topic] = []
            self.node.create_subscription(PointCloud2, topic, self._on_output(topic), reliable, raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=100))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        return self

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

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

        self._running = False
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@contextmanager
def running_graph(drive: Drive, one_process: bool = False, log_dir: Path | None = None) -> Iterator[tuple[NodeProcesses, Probe]]:
    """The graph's processes, ready, with a :class:`Probe` in this process; stopped (and the probe closed) after."""
    probe = Probe().start()
    nodes = node_processes(drive, one_process, log_dir)
    try:
        with nodes:
            nodes.wait_ready(probe.node, timeout_s=120.0)
            yield nodes, probe
    finally:
        probe.close()


def replay(probe: Probe, bag: Path, rate: float, *, seconds: float | None = None, loop: bool = False,
           stop: threading.Event | None = None, on_publish: Callable[[Any], None] | None = None) -> Any:
    """Replay ``bag`` from the probe into the graph (waiting for its subscribers); stops after ``seconds``."""
    from weedseg_ros.bag import BagReader
    from weedseg_ros.tools.replay import ReplayOptions, Replayer

    stop = stop or threading.Event()
    timer = threading.Timer(seconds, stop.set) if seconds is not None else None
    with BagReader(bag) as reader:
        topics = tuple(t for t in INPUT_TOPICS if t in reader.topics)
        options = ReplayOptions(rate=rate, loop=loop, topics=topics, wait_for_subscribers_s=30.0,
                                wait_topics={t: WAIT_TOPICS[t] for t in topics}, settle_s=0.5, linger_s=0.2)
        with Replayer(probe.node, reader, options) as replayer:
            if timer is not None:
                timer.start()
            try:
                return replayer.run(stop, on_publish=on_publish)
            finally:
                if timer is not None:
                    timer.cancel()


# -- clock jumps ------------------------------------------------------------------------------------------
#: The drive restamped this far back: stamps near zero after the drive's ~1.7e9 s (garbage of another clock).
PAST_SHIFT_NS = -1_700_000_000 * 1_000_000_000
#: ... and this far ahead (builtin_interfaces/Time holds int32 seconds: up to 2038).
FUTURE_SHIFT_NS = 300_000_000 * 1_000_000_000


def shifted_copy(source: Path, target: Path, shift_ns: int, topics: Sequence[str] = INPUT_TOPICS) -> Path:
    """``source``'s ``topics`` rewritten to ``target`` with every header stamp (and log time) moved by ``shift_ns``."""
    from rclpy.serialization import deserialize_message, serialize_message

    from weedseg_ros.bag import BagReader, BagWriter, message_class
    from weedseg_ros.msgs.time import ns_to_stamp, stamp_to_ns

    if (target / "metadata.yaml").exists():
        return target
    with BagReader(source) as reader, BagWriter(target) as writer:
        names = [t for t in topics if t in reader.topics]
        for name in names:
            writer.add_topic(name, reader.topics[name], list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages(names):
            cls = message_class(reader.topics[message.topic])
            msg = deserialize_message(message.raw, cls)
            msg.header.stamp = ns_to_stamp(stamp_to_ns(msg.header.stamp) + shift_ns)
            writer.write_raw(message.topic, message.stamp_ns + shift_ns, serialize_message(msg))
    return target


def _pass(probe: Probe, bag: Path, rate: float, lo_ns: int, hi_ns: int, quiet_s: float) -> dict[str, int]:
    """Replay ``bag`` once; the distinct stamps within ``[lo_ns, hi_ns]`` each output received during the pass."""
    before = {topic: probe.total(topic) for topic in probe.outputs}
    replay(probe, bag, rate)
    probe.wait_quiet(probe.outputs[-1], quiet_s)
    counts = {}
    with probe.lock:
        for topic in probe.outputs:
            counts[topic] = len({s for s, _ in probe.stamps[topic][before[topic]:] if lo_ns <= s <= hi_ns})
    return counts


def check_clock_jump(drive: Drive, rate: float = 0.5, out: Path | None = None, one_process: bool = False) -> dict[str, Any]:
    """Over DDS: the drive; the drive restamped ~1.7e9 s earlier (garbage of another clock); the drive (a jump
    ahead of 1.7e9 s); the drive restamped 3e8 s later; the drive (a jump back).  Scans of the drive that
    come out integrated and classified in each valid pass; lost = first pass - pass; goal <= 2."""
    work = out or Path(drive.bag).parent
    past = shifted_copy(drive.bag, work / "drive_past", PAST_SHIFT_NS)
    future = shifted_copy(drive.bag, work / "drive_future", FUTURE_SHIFT_NS)
    lo, hi = drive.scan_stamps[0], drive.scan_stamps[-1]
    quiet = 4.0 / rate
    with running_graph(drive, one_process) as (nodes, probe):
        first = _pass(probe, drive.bag, rate, lo, hi, quiet)
        _pass(probe, past, rate, lo, hi, quiet)
        ahead = _pass(probe, drive.bag, rate, lo, hi, quiet)
        _pass(probe, future, rate, lo, hi, quiet)
        back = _pass(probe, drive.bag, rate, lo, hi, quiet)
        time.sleep(1.5)
        events = {name: probe.value(name, "events clock_jump") for name in _node_names(nodes)}
        alive = not nodes.exited()
    figures: dict[str, Any] = {"scans": len(drive.scan_stamps)}
    for topic in probe.outputs:
        key = topic.rsplit("/", 1)[-1]
        figures[f"{key}_first"] = first[topic]
        figures[f"{key}_lost_after_jump_ahead"] = first[topic] - ahead[topic]
        figures[f"{key}_lost_after_jump_back"] = first[topic] - back[topic]
    figures["clock_jump_events"] = events
    figures["ok"] = alive and all(v <= 2 for k, v in figures.items() if k.endswith(("_ahead", "_back")))
    return figures


def _node_names(nodes: NodeProcesses) -> list[str]:
    return [n for n, _ in GRAPH_NODES] if ALL_IN_ONE[0] in nodes.nodes else list(nodes.nodes)


# -- shutdown ---------------------------------------------------------------------------------------------
_TRACEBACK = ("Traceback (most recent call last)", "RCLError", "Exception in thread")


def check_shutdown(drive: Drive, rounds: int = 10, rate: float = 0.5, out: Path | None = None) -> dict[str, Any]:
    """``rounds`` stops of ``weedseg_all`` and of the five node processes, alternating SIGINT and SIGTERM, each
    after a random 1-4 s of replayed traffic: every process must exit 0 within 5 s with no traceback."""
    rng = np.random.default_rng(2024)
    failures: list[str] = []
    exit_s: list[float] = []
    stops = 0
    probe = Probe(outputs=()).start()
    try:
        for round_ in range(rounds):
            for one_process in (True, False):
                sig = (signal.SIGINT, signal.SIGTERM)[(round_ + int(one_process)) % 2]
                nodes = node_processes(drive, one_process, None if out is None else out / f"shutdown_{round_}")
                nodes.start()
                try:
                    nodes.wait_ready(probe.node, timeout_s=120.0)
                    stop = threading.Event()
                    traffic = threading.Thread(target=replay, args=(probe, drive.bag, rate),
                                               kwargs={"loop": True, "stop": stop}, daemon=True)
                    traffic.start()
                    time.sleep(float(rng.uniform(1.0, 4.0)))
                    started = time.monotonic()
                    for process in nodes.processes.values():
                        process.send_signal(sig)
                    for name, process in nodes.processes.items():
                        try:
                            code = process.wait(timeout=5.0)
                        except subprocess.TimeoutExpired:
                            code = None
                        exit_s.append(time.monotonic() - started)
                        stops += 1
                        log = nodes.log(name)
                        if code != 0 or any(marker in log for marker in _TRACEBACK):
                            tail = "\n".join(log.splitlines()[-15:])
                            failures.append(f"{name} on {signal.Signals(sig).name}: exit {code}\n{tail}")
                    stop.set()
                    traffic.join(timeout=30.0)
                finally:
                    nodes.stop(timeout_s=5.0)
                    if nodes._tmp is not None:
                        nodes._tmp.cleanup()
    finally:
        probe.close()
    figures = {"stops": stops, "failures": len(failures), "exit_s_max": max(exit_s, default=float("nan")),
               "exit_s_median": float(np.median(exit_s)) if exit_s else float("nan")}
    for failure in failures:
        print(f"shutdown failure: {failure}", file=sys.stderr)
    figures["ok"] = not failures and figures["exit_s_max"] <= 5.0
    return figures


# -- command line -----------------------------------------------------------------------------------------
CHECKS: dict[str, Callable[..., dict[str, Any]]] = {"clock-jump": check_clock_jump, "shutdown": check_shutdown}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m weedseg_ros.tools.longday", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checks", nargs="+", choices=[*CHECKS, "all"])
    parser.add_argument("--out", type=Path, default=Path("longday_out"), help="drive, model and logs")
    parser.add_argument("--rounds", type=int, default=10, help="shutdown: stops of each kind of graph")
    args = parser.parse_args(argv)
    drive = prepare_drive(args.out)
    names = list(CHECKS) if "all" in args.checks else args.checks
    ok = True
    for name in names:
        started = time.monotonic()
        kwargs = {"rounds": args.rounds} if name == "shutdown" else {}
        figures = CHECKS[name](drive, out=args.out, **kwargs)
        figures["wall_s"] = round(time.monotonic() - started, 1)
        print(f"{name}: {json.dumps(figures, default=float)}", flush=True)
        ok = ok and bool(figures["ok"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
