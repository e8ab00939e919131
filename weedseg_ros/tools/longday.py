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
* ``fuzz``: malformed messages of every input type published into the running graph (the VLP-16 drive's, then
  the line-scan drive's with an IMU and compressed images), then the valid drive:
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

from weedseg_ros.graph import TOPICS, absolute, input_subscribers, publishers, subscribers
from weedseg_ros.tools.graph import ALL_IN_ONE, GRAPH_NODES, NodeProcesses

__all__ = ["Drive", "prepare_drive", "Probe", "running_graph", "check_shutdown", "main"]

REPO = Path(__file__).resolve().parents[2]
#: The graph inputs a drive may hold (a replay sends those the bag has), by graph description key and
#: transport: VLP-16 or line scan, raw or compressed images, with or without an IMU.
_INPUTS = (("lidar_points", "raw"), ("scan", "raw"), ("imu", "raw"), ("odom", "raw"), ("image", "raw"),
           ("image", "compressed"), ("camera_info", "raw"))
INPUT_TOPICS = tuple(absolute(key, transport=transport) for key, transport in _INPUTS)
WAIT_TOPICS = {absolute(key, transport=transport): input_subscribers()[absolute(key)] for key, transport in _INPUTS}
SCAN_TOPICS = {"vlp16": absolute("lidar_points"), "linescan": absolute("scan")}
#: Environment of the node processes: one BLAS thread each (the machine has few cores); a crash (SIGSEGV,
#: SIGABRT...) prints every thread's Python stack into the node's log.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}


# -- the drive and its model ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Drive:
    """A simulated drive (rosbag2 with calibration.yaml) and a model trained on it with the nodes' features."""

    bag: Path
    model: Path
    scan_stamps: tuple[int, ...]  # header stamps of the drive's scans, in order
    params: tuple[Path, ...]
    scan_topic: str = SCAN_TOPICS["vlp16"]

    @property
    def span_s(self) -> float:
        return (self.scan_stamps[-1] - self.scan_stamps[0]) / 1e9


def prepare_drive(out: Path, seconds: float = 3.0, seed: int = 7, *, sensor: str = "vlp16", imu: bool = False,
                  compression: str = "none") -> Drive:
    """The drive (``sensor`` of :data:`SCAN_TOPICS`, optionally with an IMU and compressed images) and its model
    in ``out`` (made once, reused while present)."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns

    out.mkdir(parents=True, exist_ok=True)
    variant = "".join(f"_{v}" for v, on in ((sensor, sensor != "vlp16"), ("imu", imu), (compression, compression != "none"))
                      if on)
    bag = out / f"drive_{seconds:g}s_{seed}{variant}"
    model = out / f"model_{seconds:g}s_{seed}{variant}.npz"
    if not (bag / "metadata.yaml").exists():
        from weedseg_ros.sim.config import sim_config
        from weedseg_ros.sim.recording import simulate_recording

        if bag.exists():
            import shutil

            shutil.rmtree(bag)
        import dataclasses

        config = sim_config("boxwood", sensor, seconds=seconds, seed=seed, day=2)
        config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=imu),
                                     camera=dataclasses.replace(config.camera, compression=compression))
        simulate_recording(config, bag, progress=False)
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
        stamps = tuple(stamp_to_ns(reader.decode(m).header.stamp) for m in reader.messages([SCAN_TOPICS[sensor]]))
    return Drive(bag, model, stamps, (REPO / "config" / "weedseg.yaml", bag / "calibration.yaml"), SCAN_TOPICS[sensor])


#: Node parameters that make every node take every message (no skipping while busy): for checks that compare
#: two passes of a drive, so that what a busy machine skips does not count as lost.
EVERY_MESSAGE = {"qos.newest_only": False}


def node_processes(drive: Drive, one_process: bool, log_dir: Path | None = None,
                   parameters: dict[str, Any] | None = None) -> NodeProcesses:
    """The graph with the drive's model (and ``parameters`` for every node): the five node processes, or
    ``weedseg_all``."""
    if one_process:
        names = [ALL_IN_ONE[0]]
        per_node = {ALL_IN_ONE[0]: {f"{n}:model_path": str(drive.model) for n in ("feature_extractor", "classifier")}}
    else:
        names = [name for name, _ in GRAPH_NODES]
        per_node = {n: {"model_path": str(drive.model)} for n in ("feature_extractor", "classifier")}
    every_node = dict(parameters or {})
    return NodeProcesses(names, drive.params, parameters=every_node, node_parameters=per_node, env=NODE_ENV,
                         log_dir=log_dir)


# -- the probe: publishes into the graph, listens to its outputs and diagnostics ----------------------------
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
        self.node.create_subscription(DiagnosticArray, absolute("diagnostics"), self._on_diagnostics, QoSProfile(depth=100))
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
           stop: threading.Event | None = None, on_publish: Callable[[Any], None] | None = None) -> Any:
    """Replay ``bag`` from the probe into the graph (waiting for its subscribers); stops after ``seconds``."""
    from weedseg_ros.bag.reader import BagReader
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

    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.bag.types import message_class
    from weedseg_ros.bag.writer import BagWriter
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
    with running_graph(drive, one_process, parameters=EVERY_MESSAGE) as (nodes, probe):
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


# -- fuzz -----------------------------------------------------------------------------------------------------
_HUGE = (0, 1, 3, 7, 2**16, 2**31 - 1, 2**32 - 1)


def _zero_stamp(msg: Any, rng: np.random.Generator) -> None:
    msg.header.stamp.sec = int(rng.choice([0, -1, -(2**31)]))
    msg.header.stamp.nanosec = 0


def _cut_data(msg: Any, rng: np.random.Generator) -> None:
    data = bytes(msg.data)
    msg.data = data[: int(rng.integers(0, max(len(data), 1)))] if rng.random() < 0.7 else data + bytes(int(rng.integers(1, 999)))


def _cloud_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    from sensor_msgs.msg import PointField

    def dims(msg, rng):
        setattr(msg, str(rng.choice(["height", "width", "point_step", "row_step"])), int(rng.choice(_HUGE)))

    def field_type(msg, rng):
        field = msg.fields[int(rng.integers(0, len(msg.fields)))]
        field.datatype = int(rng.choice([0, 9, 200, 255]))

    def field_place(msg, rng):
        field = msg.fields[int(rng.integers(0, len(msg.fields)))]
        if rng.random() < 0.5:
            field.offset = int(rng.choice(_HUGE))
        else:
            field.count = int(rng.choice([0, 2**16, 2**31]))

    def no_z(msg, rng):
        msg.fields = [f for f in msg.fields if f.name != "z"]

    def duplicate(msg, rng):
        msg.fields = list(msg.fields) + [PointField(name="x", offset=0, datatype=8, count=1)]

    return [dims, field_type, field_place, no_z, duplicate, _cut_data, _zero_stamp]


def _image_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    def dims(msg, rng):
        setattr(msg, str(rng.choice(["height", "width", "step"])), int(rng.choice(_HUGE)))

    def encoding(msg, rng):
        msg.encoding = str(rng.choice(["", "rgb9", "bayer_xyz8", "32FC9", "yuv422", "16UC3", "jpeg"]))

    return [dims, encoding, _cut_data, _zero_stamp]


def _camera_info_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    def k(msg, rng):
        values = list(msg.k)
        values[int(rng.choice([0, 2, 4, 5, 8]))] = float(rng.choice([np.nan, np.inf, -np.inf, 0.0, -1.0]))
        msg.k = values

    def distortion(msg, rng):
        if rng.random() < 0.5:
            msg.distortion_model = str(rng.choice(["", "fisheye9", "plumb_bobby"]))
        else:
            msg.d = [float(v) for v in rng.choice([np.nan, np.inf, 1e308], size=int(rng.integers(1, 15)))]

    def size(msg, rng):
        setattr(msg, str(rng.choice(["height", "width"])), int(rng.choice([0, 2**31 - 1, 2**32 - 1])))

    def p(msg, rng):
        values = list(msg.p)
        values[int(rng.integers(0, 12))] = float(rng.choice([np.nan, np.inf]))
        msg.p = values

    return [k, distortion, size, p, _zero_stamp]


def _odometry_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    def quaternion(msg, rng):
        q = msg.pose.pose.orientation
        setattr(q, str(rng.choice(["x", "y", "z", "w"])), float(rng.choice([np.nan, np.inf, 1e300])))
        if rng.random() < 0.5:
            q.x = q.y = q.z = q.w = 0.0

    def position(msg, rng):
        setattr(msg.pose.pose.position, str(rng.choice(["x", "y", "z"])), float(rng.choice([np.nan, np.inf, -np.inf])))

    def frames(msg, rng):
        if rng.random() < 0.5:
            msg.header.frame_id = str(rng.choice(["", "map", "/odom", "odom ", "base_link"]))  # not a topic: frames
        else:
            msg.child_frame_id = str(rng.choice(["", "base_footprint", "odom", "/base_link"]))

    return [quaternion, position, frames, _zero_stamp]


def _laserscan_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    def angles(msg, rng):
        setattr(msg, str(rng.choice(["angle_min", "angle_max", "angle_increment"])),
                float(rng.choice([np.nan, np.inf, 0.0, 1e9, -1e9])))

    def ranges(msg, rng):
        values = list(msg.ranges)
        msg.ranges = values[: int(rng.integers(0, max(len(values) - 1, 1)))] if rng.random() < 0.7 else values * 2

    def limits(msg, rng):
        if rng.random() < 0.5:
            msg.range_min, msg.range_max = msg.range_max + 1.0, msg.range_min
        else:
            setattr(msg, str(rng.choice(["range_min", "range_max", "time_increment"])), float(rng.choice([np.nan, -1.0, np.inf])))

    def intensities(msg, rng):
        msg.intensities = [1.0] * int(rng.choice([1, 3, len(msg.ranges) + 5]))

    return [angles, ranges, limits, intensities, _zero_stamp]


def _imu_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    def orientation(msg, rng):
        q = msg.orientation
        setattr(q, str(rng.choice(["x", "y", "z", "w"])), float(rng.choice([np.nan, np.inf, 1e300])))
        if rng.random() < 0.5:
            q.x = q.y = q.z = q.w = 0.0

    def no_orientation(msg, rng):
        covariance = list(msg.orientation_covariance)
        covariance[0] = -1.0
        msg.orientation_covariance = covariance

    def frame(msg, rng):
        msg.header.frame_id = str(rng.choice(["", "imu_link", "/base_link", "odom"]))  # not a topic: frames

    return [orientation, no_orientation, frame, _zero_stamp]


def _compressed_image_mutations() -> list[Callable[[Any, np.random.Generator], None]]:
    def image_format(msg, rng):
        msg.format = str(rng.choice(["", "bmp", "rgb8; tiff compressed bgr8", "32FC1; compressedDepth png", "jpeg2000"]))

    def garbage(msg, rng):
        msg.data = rng.integers(0, 256, int(rng.integers(0, 4096)), dtype=np.uint8).tobytes()

    def cut(msg, rng):
        data = bytes(msg.data)
        msg.data = data[: int(rng.integers(0, max(len(data) // 4, 1)))]

    return [image_format, garbage, cut, _zero_stamp]


_MUTATIONS: dict[str, Callable[[], list[Callable[[Any, np.random.Generator], None]]]] = {
    absolute("lidar_points"): _cloud_mutations, absolute("scan"): _laserscan_mutations, absolute("imu"): _imu_mutations,
    absolute("image"): _image_mutations, absolute("image", transport="compressed"): _compressed_image_mutations,
    absolute("camera_info"): _camera_info_mutations, absolute("odom"): _odometry_mutations}


def _refused_by_nodes(topic: str) -> Callable[[Any], bool]:
    """Whether the node taking ``topic`` refuses the message at its door (the converters and checks they call)."""
    from weedseg_ros.core.transforms import require_frame
    from weedseg_ros.errors import WeedsegError
    from weedseg_ros.msgs.camera_info import camera_info_to_model
    from weedseg_ros.msgs.geometry import imu_to_rotation, odometry_to_matrix
    from weedseg_ros.msgs.image import image_input
    from weedseg_ros.msgs.laserscan import scan_to_cloud
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.nodes.node import header_stamp_ns

    _, check_image, decode_image = image_input("raw")
    _, check_compressed, decode_compressed = image_input("compressed")

    def odometry(msg):
        require_frame(msg.header.frame_id, "odom", "odometry")
        require_frame(msg.child_frame_id or "", "base_link", "odometry child frame")
        odometry_to_matrix(msg)

    def imu(msg):
        require_frame(msg.header.frame_id, "base_link", "IMU (imu_frame)")
        imu_to_rotation(msg)

    decode = {absolute("lidar_points"): lambda m: cloud_to_array(m, keep_organized=True), absolute("scan"): scan_to_cloud,
              absolute("imu"): imu, absolute("odom"): odometry,
              absolute("image"): lambda m: (check_image(m), decode_image(m)),
              absolute("image", transport="compressed"): lambda m: (check_compressed(m), decode_compressed(m)),
              absolute("camera_info"): camera_info_to_model}[topic]

    def refused(msg) -> bool:
        try:
            header_stamp_ns(msg)
            decode(msg)
        except (WeedsegError, ValueError, OverflowError):
            return True
        return False

    return refused


def fuzz_messages(bag: Path, count: int, seed: int = 14) -> list[tuple[str, Any]]:
    """``count`` malformed messages for the graph's inputs, mutated (1-3 times) from the drive's own messages,
    each taken through the wire format and refused by the node that takes it (:func:`_refused_by_nodes`)."""
    import copy

    from rclpy.serialization import deserialize_message, serialize_message

    from weedseg_ros.bag.reader import BagReader

    rng = np.random.default_rng(seed)
    with BagReader(bag) as reader:
        mutations = {t: make() for t, make in _MUTATIONS.items() if t in reader.topics}
        bases = {t: [reader.decode(m) for m in reader.messages([t])][:5] for t in mutations}
    refused = {t: _refused_by_nodes(t) for t in mutations}
    topics = list(mutations)
    out: list[tuple[str, Any]] = []
    attempts = 0
    while len(out) < count:
        attempts += 1
        if attempts > 20 * count:
            raise RuntimeError(f"the mutator made only {len(out)} refused messages in {attempts} attempts")
        topic = topics[len(out) % len(topics)]
        msg = copy.deepcopy(bases[topic][int(rng.integers(0, len(bases[topic])))])
        for _ in range(int(rng.integers(1, 4))):
            mutations[topic][int(rng.integers(0, len(mutations[topic])))](msg, rng)
        try:
            wire = serialize_message(msg)
        except Exception:  # noqa: BLE001 - a value rclpy cannot send (out of its type's range): not a message
            continue
        msg = deserialize_message(wire, type(msg))
        if refused[topic](msg):
            out.append((topic, wire))
    return out


#: the drive's inputs each node subscribes
_GRAPH_INPUT_OF = {name: tuple(absolute(key, transport=transport) for key, transport in _INPUTS if name in subscribers(key))
                   for name, _ in GRAPH_NODES if any(name in subscribers(key) for key, _ in _INPUTS)}
#: the topics the graph's nodes publish
_NODE_OUTPUTS = frozenset(absolute(key) for key in TOPICS if publishers(key))


def _books(probe: Probe, nodes: Sequence[str]) -> dict[str, dict[str, float]]:
    """Per node: messages received on its graph inputs, processed, dropped by reason (diagnostics totals)."""
    books = {}
    for name in nodes:
        received = probe.prefixed(name, "received since start ")
        by_input = {t: received[t] for t in _GRAPH_INPUT_OF.get(name, ()) if t in received}
        books[name] = {"received": sum(by_input.values()), "received by input": by_input,
                       "processed": probe.value(name, "processed since start"),
                       **{f"drop {k}": v for k, v in probe.prefixed(name, "drops ").items()}}
    return books


def check_fuzz(drive: Drive, count: int = 5000, rate: float = 0.5, out: Path | None = None,
               one_process: bool = False, per_second: float = 400.0) -> dict[str, Any]:
    """The drive (first pass); ``count`` malformed messages published into the running graph; the drive again.
    The nodes take every message (:data:`EVERY_MESSAGE`), so the passes differ by what the fuzz did only.
    Goals: no process exits, no ``internal_error``, every fuzz message a node received dropped with a reason
    and none processed, the drive after the fuzz classified within 2 scans of the first pass."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.bag.types import message_class

    garbage = fuzz_messages(drive.bag, count)
    lo, hi = drive.scan_stamps[0], drive.scan_stamps[-1]
    quiet = 4.0 / rate
    with running_graph(drive, one_process, parameters=EVERY_MESSAGE) as (nodes, probe):
        names = _node_names(nodes)
        first = _pass(probe, drive.bag, rate, lo, hi, quiet)
        time.sleep(2.5)  # a diagnostics period after the pass
        before = _books(probe, names)
        with BagReader(drive.bag) as reader:
            types = {t: message_class(reader.topics[t]) for t in INPUT_TOPICS if t in reader.topics}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        publishers = {t: probe.node.create_publisher(types[t], t, qos) for t in types}
        time.sleep(2.0)  # discovery
        started = time.monotonic()
        for k, (topic, wire) in enumerate(garbage):
            publishers[topic].publish(wire)
            delay = started + (k + 1) / per_second - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        fuzz_s = time.monotonic() - started
        time.sleep(4.0)  # the nodes work through their queues; then a diagnostics period
        after = _books(probe, names)
        for publisher in publishers.values():
            probe.node.destroy_publisher(publisher)
        second = _pass(probe, drive.bag, rate, lo, hi, quiet)
        exited = nodes.exited()
        internal = {n: probe.value(n, "drops internal_error") for n in names}
    books = {}
    for name in _GRAPH_INPUT_OF:
        delta = {k: after[name].get(k, 0.0) - before[name].get(k, 0.0) for k in after[name] if k != "received by input"}
        reasons = {k[5:]: int(v) for k, v in delta.items() if k.startswith("drop ") and v > 0 and k != "drop skipped_while_busy"}
        by_input = {t: int(n - before[name]["received by input"].get(t, 0.0))
                    for t, n in after[name]["received by input"].items()}
        books[name] = {"received": int(delta["received"]), "received_by_input": by_input,
                       "processed": int(delta["processed"]), "dropped": sum(reasons.values()), "reasons": reasons}
    lost = {t.rsplit("/", 1)[-1]: first[t] - second[t] for t in probe.outputs}
    figures = {"fuzz_messages": len(garbage), "fuzz_s": round(fuzz_s, 1), "per_node": books, "exited": exited,
               "internal_errors": internal, "first_pass": {t.rsplit("/", 1)[-1]: n for t, n in first.items()},
               "lost_after_fuzz": lost}
    figures["ok"] = (not exited and not any(internal.values()) and all(v <= 2 for v in lost.values())
                     and all(b["processed"] == 0 and b["dropped"] == b["received"] > 0 for b in books.values()))
    return figures


# -- overload and soak ----------------------------------------------------------------------------------------
class _Looping:
    """A looped replay in a thread, with the wall time each scan stamp was last published and the loop starts."""

    def __init__(self, probe: Probe, drive: Drive, rate: float) -> None:
        self.published: dict[int, float] = {}
        self.loop_starts: list[float] = []
        self.scans = 0
        self._last: int | None = None
        self._stop = threading.Event()
        self._scan_topic = drive.scan_topic
        self._stamps = _scan_stamp_of_log_time(drive)
        self._thread = threading.Thread(target=replay, args=(probe, drive.bag, rate),
                                        kwargs={"loop": True, "stop": self._stop, "on_publish": self._on_publish},
                                        daemon=True)

    def _on_publish(self, message: Any) -> None:
        if message.topic != self._scan_topic:
            return
        stamp = self._stamps[message.stamp_ns]
        now = time.monotonic()
        if self._last is None or stamp < self._last:
            self.loop_starts.append(now)
        self._last = stamp
        self.published[stamp] = now
        self.scans += 1

    def __enter__(self) -> _Looping:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=60.0)


def _scan_stamp_of_log_time(drive: Drive) -> dict[int, int]:
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns

    with BagReader(drive.bag) as reader:
        return {m.stamp_ns: stamp_to_ns(reader.decode(m).header.stamp) for m in reader.messages([drive.scan_topic])}


def _rss(nodes: NodeProcesses) -> dict[str, float]:
    from weedseg_ros.tools.demo import process_usage

    return {name: process_usage(process.pid)[1] for name, process in nodes.processes.items()}


def _latencies(probe: Probe, looping: _Looping, since: float, topic: str = absolute("classified")) -> list[tuple[float, float]]:
    """``(arrival, latency)`` of the outputs that arrived after ``since`` (latency from the scan's newest publication)."""
    with probe.lock:
        arrivals = [(a, s) for s, a in probe.stamps[topic] if a >= since]
    return [(a, a - looping.published[s]) for a, s in arrivals if s in looping.published and looping.published[s] <= a]


def _edge_books(probe: Probe, names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Per node: messages of the other weedseg nodes published to it, received, and skipped while busy."""
    published: dict[str, float] = {}
    for name in names:
        for topic, n in probe.prefixed(name, "published since start ").items():
            published[topic] = published.get(topic, 0.0) + n
    books = {}
    for name in names:
        received = {t: n for t, n in probe.prefixed(name, "received since start ").items() if t in _NODE_OUTPUTS}
        skipped = probe.prefixed(name, "skipped since start ")
        books[name] = {"published_to": sum(published.get(t, 0.0) for t in received), "received": sum(received.values()),
                       "skipped_while_busy": sum(skipped.get(t, 0.0) for t in received)}
    return books


def check_overload(drive: Drive, seconds: float = 60.0, rate: float = 3.0, out: Path | None = None,
                   one_process: bool = False, recovery_window_s: float = 15.0) -> dict[str, Any]:
    """The drive at 1x (the baseline latency), then looped at ``rate`` for ``seconds``, then at 1x again.
    Goals: no process exits; each process's RSS within 20 % of its value after the first overload loop; the
    messages between the nodes all received or counted as skipped; the graph back at its 1x latency within 2 s
    of the overload's end (recovery: from the switch to the first classified output from which on every
    output from which on 90 % of the outputs have a latency within 1.5x the baseline's 90th percentile + 0.2 s,
    as the baseline itself has by construction)."""
    with running_graph(drive, one_process, None if out is None else out / "overload_logs") as (nodes, probe):
        names = _node_names(nodes)
        started = time.monotonic()
        with _Looping(probe, drive, 1.0) as baseline:
            while len(baseline.loop_starts) < 2 and time.monotonic() - started < 120:
                time.sleep(0.1)
        time.sleep(2.0)
        base = [lat for _, lat in _latencies(probe, baseline, started)]
        bound = 1.5 * float(np.percentile(base, 90)) + 0.2 if base else float("nan")
        rss_samples: list[tuple[float, dict[str, float]]] = []
        rss_after_first: dict[str, float] | None = None
        before = _books(probe, names)
        edges_before = _edge_books(probe, names)
        overload_start = time.monotonic()
        with _Looping(probe, drive, rate) as loading:
            while time.monotonic() - overload_start < seconds and not nodes.exited():
                time.sleep(1.0)
                rss = _rss(nodes)
                rss_samples.append((time.monotonic() - overload_start, rss))
                if rss_after_first is None and len(loading.loop_starts) >= 2:
                    rss_after_first = rss
            loops = len(loading.loop_starts)
            scans_loaded = loading.scans
        switch = time.monotonic()
        with _Looping(probe, drive, 1.0) as recovery:
            time.sleep(recovery_window_s)
        time.sleep(2.0)
        after = _books(probe, names)
        edges = _edge_books(probe, names)
        exited = nodes.exited()
        lat = _latencies(probe, recovery, switch)
        recovered_at = None
        for k, (arrival, latency) in enumerate(lat):
            rest = [l2 <= bound for _, l2 in lat[k:]]
            if latency <= bound and sum(rest) >= 0.9 * len(rest):
                recovered_at = arrival - switch
                break
        tail = [a for a, _ in lat if recovered_at is not None and a - switch >= recovered_at]
        rate_after = (len(tail) - 1) / (tail[-1] - tail[0]) if len(tail) > 2 else 0.0
    last_rss = rss_samples[-1][1] if rss_samples else {}
    first_rss = rss_after_first or (rss_samples[0][1] if rss_samples else {})
    growth = {n: round(100.0 * (last_rss[n] - first_rss[n]) / first_rss[n], 1) for n in last_rss if first_rss.get(n)}
    skipped = {n: {k[5:]: int(after[n].get(k, 0) - before[n].get(k, 0)) for k in after[n]
                   if k.startswith("drop ") and after[n].get(k, 0) > before[n].get(k, 0)} for n in names}
    # counted from the end of the baseline: what discovery lost while the processes were starting is not overload
    uncounted = {n: int(sum(sign * (b[k] - edges_before[n][k]) for k, sign in
                            (("published_to", 1), ("received", -1), ("skipped_while_busy", -1))))
                 for n, b in edges.items() if b["published_to"] - edges_before[n]["published_to"]}
    scan_period = float(np.median(np.diff(drive.scan_stamps))) / 1e9
    figures = {"overload_s": round(time.monotonic() - overload_start - recovery_window_s - 2.0, 1), "rate": rate,
               "loops": loops, "scans_published": scans_loaded, "exited": exited,
               "rss_mib_after_first_loop": {n: round(v, 1) for n, v in first_rss.items()},
               "rss_mib_end": {n: round(v, 1) for n, v in last_rss.items()}, "rss_growth_percent": growth,
               "drops_during_overload": skipped, "uncounted_between_nodes": uncounted,
               "baseline_latency_p90_s": round(float(np.percentile(base, 90)), 3) if base else None,
               "latency_bound_s": round(bound, 3), "recovery_s": None if recovered_at is None else round(recovered_at, 2),
               "classified_hz_after_recovery": round(rate_after, 2), "scan_hz": round(1.0 / scan_period, 2)}
    figures["ok"] = (not exited and all(abs(g) <= 20.0 for g in growth.values()) and recovered_at is not None
                     and recovered_at <= 2.0 and all(abs(u) <= 2 for u in uncounted.values()))
    return figures


def _slope_mib_per_min(samples: list[tuple[float, float]]) -> float:
    t = np.array([s for s, _ in samples]) / 60.0
    v = np.array([m for _, m in samples])
    return float(np.polyfit(t, v, 1)[0]) if t.size >= 3 else float("nan")


def check_soak(drive: Drive, seconds: float = 600.0, rate: float = 1.0, out: Path | None = None,
               one_process: bool = False, sample_s: float = 5.0) -> dict[str, Any]:
    """The drive looped at ``rate`` for ``seconds``: memory slope per process [MiB/min] after the first loop,
    every ``queue *`` the nodes report (largest value in the first and in the last third), and the diagnostics
    that were not OK outside the loop points (1 s before to 5 s after a loop starts)."""
    with running_graph(drive, one_process, None if out is None else out / "soak_logs") as (nodes, probe):
        names = _node_names(nodes)
        rss: dict[str, list[tuple[float, float]]] = {}
        queues: dict[str, list[tuple[float, float]]] = {}
        start = time.monotonic()
        with _Looping(probe, drive, rate) as looping:
            while time.monotonic() - start < seconds and not nodes.exited():
                time.sleep(sample_s)
                now = time.monotonic() - start
                if len(looping.loop_starts) >= 2:
                    for name, value in _rss(nodes).items():
                        rss.setdefault(name, []).append((now, value))
                for name in names:
                    for queue, value in probe.prefixed(name, "queue ").items():
                        queues.setdefault(f"{name}.{queue}", []).append((now, value))
            loop_starts = list(looping.loop_starts)
            scans = looping.scans
        exited = nodes.exited()
        with probe.lock:
            levels = [entry for entry in probe.levels if start <= entry[0]]
    outside = [(round(t - start, 1), n, lvl, msg) for t, n, lvl, msg in levels
               if lvl != 0 and not any(-1.0 <= t - loop <= 5.0 for loop in loop_starts)]
    third = seconds / 3.0
    queue_growth = {}
    for name, samples in queues.items():
        early = [v for t, v in samples if t <= third]
        late = [v for t, v in samples if t >= 2 * third]
        if early and late:
            queue_growth[name] = (max(early), max(late))
    growing = {n: v for n, v in queue_growth.items() if v[1] > max(1.2 * v[0], v[0] + 2)}
    slopes = {n: round(_slope_mib_per_min(v), 3) for n, v in rss.items()}
    figures = {"soak_s": round(time.monotonic() - start, 1), "rate": rate, "loops": len(loop_starts), "scans": scans,
               "exited": exited, "rss_mib_first": {n: round(v[0][1], 1) for n, v in rss.items() if v},
               "rss_mib_last": {n: round(v[-1][1], 1) for n, v in rss.items() if v}, "rss_slope_mib_per_min": slopes,
               "queues_max_first_last_third": queue_growth, "queues_growing": growing,
               "statuses": len(levels), "not_ok_total": sum(1 for entry in levels if entry[2] != 0),
               "loop_windows_cover_percent": round(min(100.0, 100.0 * 6.0 * len(loop_starts) / max(seconds, 1e-9)), 1),
               "not_ok_outside_loop_points": len(outside), "not_ok_examples": outside[:5]}
    figures["ok"] = not exited and not growing and not outside and all(abs(v) < 1.0 for v in slopes.values())
    return figures


# -- shutdown ---------------------------------------------------------------------------------------------
_TRACEBACK = ("Traceback (most recent call last)", "RCLError", "Exception in thread")


def check_shutdown(drive: Drive, rounds: int = 10, rate: float = 0.5, out: Path | None = None, *,
                   graphs: Sequence[str] = ("all", "five"), signals: Sequence[str] = ("INT", "TERM"),
                   delay_s: tuple[float, float] = (1.0, 4.0)) -> dict[str, Any]:
    """``rounds`` stops of each of ``graphs`` (``all``: ``weedseg_all``; ``five``: the node processes), each after a
    random ``delay_s`` of replayed traffic, the signal cycling through ``signals`` (``INT``, ``TERM``) and
    shifted by one between the graphs: every process must exit 0 within 5 s with no traceback.  A failure's log
    tail is printed (with ``PYTHONFAULTHANDLER`` of :data:`NODE_ENV`, a crash's stacks of every thread)."""
    rng = np.random.default_rng(2024)
    failures: list[str] = []
    exit_s: list[float] = []
    stops = 0
    by_exit: dict[str, int] = {}
    probe = Probe(outputs=()).start()
    try:
        for round_ in range(rounds):
            for shift, kind in enumerate(graphs):
                sig = signal.Signals[f"SIG{signals[(round_ + shift) % len(signals)]}"]
                nodes = node_processes(drive, kind == "all", None if out is None else out / f"shutdown_{round_}")
                nodes.start()
                try:
                    nodes.wait_ready(probe.node, timeout_s=120.0)
                    stop = threading.Event()
                    traffic = threading.Thread(target=replay, args=(probe, drive.bag, rate),
                                               kwargs={"loop": True, "stop": stop}, daemon=True)
                    traffic.start()
                    time.sleep(float(rng.uniform(*delay_s)))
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
                        by_exit[f"{name} {sig.name}: {code}"] = by_exit.get(f"{name} {sig.name}: {code}", 0) + 1
                        log = nodes.log(name)
                        if code != 0 or any(marker in log for marker in _TRACEBACK):
                            tail = "\n".join(log.splitlines()[-60:])
                            failures.append(f"{name} on {sig.name}: exit {code}\n{tail}")
                    stop.set()
                    traffic.join(timeout=30.0)
                finally:
                    nodes.stop(timeout_s=5.0)
                    if nodes._tmp is not None:
                        nodes._tmp.cleanup()
    finally:
        probe.close()
    figures = {"stops": stops, "failures": len(failures), "exit_s_max": max(exit_s, default=float("nan")),
               "exit_s_median": float(np.median(exit_s)) if exit_s else float("nan"), "exit_codes": by_exit}
    for failure in failures:
        print(f"shutdown failure: {failure}", file=sys.stderr)
    figures["ok"] = not failures and figures["exit_s_max"] <= 5.0
    return figures


# -- command line -----------------------------------------------------------------------------------------
CHECKS: dict[str, Callable[..., dict[str, Any]]] = {"clock-jump": check_clock_jump, "shutdown": check_shutdown,
                                                   "fuzz": check_fuzz, "overload": check_overload, "soak": check_soak}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m weedseg_ros.tools.longday", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checks", nargs="+", choices=[*CHECKS, "all"])
    parser.add_argument("--out", type=Path, default=Path("longday_out"), help="drive, model and logs")
    parser.add_argument("--rounds", type=int, default=10, help="shutdown: stops of each kind of graph")
    parser.add_argument("--graphs", nargs="+", choices=("all", "five"), default=["all", "five"],
                        help="shutdown: weedseg_all and/or the five node processes")
    parser.add_argument("--signals", nargs="+", choices=("INT", "TERM"), default=["INT", "TERM"],
                        help="shutdown: the signals, in turn")
    parser.add_argument("--count", type=int, default=5000, help="fuzz: malformed messages")
    parser.add_argument("--overload-seconds", type=float, default=60.0, help="overload: seconds at 3x")
    parser.add_argument("--soak-seconds", type=float, default=600.0, help="soak: seconds at 1x")
    parser.add_argument("--drive-seconds", type=float, default=3.0,
                        help="length of the simulated drive of clock-jump, shutdown and fuzz")
    parser.add_argument("--loop-drive-seconds", type=float, default=20.0,
                        help="length of the drive that overload and soak loop: longer than the 6 s a loop point "
                             "excuses, so the soak's diagnostics are checked between the loop points")
    args = parser.parse_args(argv)
    names = list(CHECKS) if "all" in args.checks else args.checks
    drive = prepare_drive(args.out, args.drive_seconds)
    loop_drive = prepare_drive(args.out, args.loop_drive_seconds) if {"overload", "soak"} & set(names) else drive
    ok = True
    for name in names:
        kwargs = {"shutdown": {"rounds": args.rounds, "graphs": args.graphs, "signals": args.signals}, "fuzz": {"count": args.count},
                  "overload": {"seconds": args.overload_seconds}, "soak": {"seconds": args.soak_seconds}}.get(name, {})
        runs = [("", loop_drive if name in ("overload", "soak") else drive)]
        if name == "fuzz":  # the line-scan robot's inputs too: LaserScan, Imu, CompressedImage
            runs.append((" (line scan, imu, compressed)", prepare_drive(args.out, args.drive_seconds, sensor="linescan",
                                                                         imu=True, compression="jpeg")))
        for label, run_drive in runs:
            started = time.monotonic()
            figures = CHECKS[name](run_drive, out=args.out, **kwargs)
            figures["wall_s"] = round(time.monotonic() - started, 1)
            print(f"{name}{label}: {json.dumps(figures, default=float)}", flush=True)
            ok = ok and bool(figures["ok"])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
