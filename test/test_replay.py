"""Replay tool: a recording replayed in a separate process arrives complete, bit-exact, with /clock and timing.

The subscribers here count every message; to stay robust on a loaded 2-core machine the recording is
modest (a few hundred small messages, one burst per QoS kind), subscriber depths match the publisher's,
and the replay waits for our subscribers (plus a settle pause) before it starts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, PointCloud2, PointField

from weedseg_ros.bag.reader import BagReader
from weedseg_ros.bag.writer import BagWriter
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.time import stamp_to_ns
from weedseg_ros.tools import cli, replay, ros_process
from weedseg_ros.tools.replay import ReplayOptions, Replayer

REPO = Path(__file__).resolve().parents[1]
CLOUD, IMAGE, ODOM = "/lidar/points", "/camera/image_raw", "/odom"
BASE_NS = 1_700_000_000 * 1_000_000_000
DEPTH = 1000
BEST_EFFORT = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)
RELIABLE = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE)


def cloud_msg(i: int) -> PointCloud2:
    msg = PointCloud2()
    msg.header.frame_id = "lidar"
    msg.height, msg.width = 1, 1000
    msg.fields = [PointField(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("xyzi")]
    msg.point_step, msg.row_step = 16, 16_000
    msg.data = np.random.default_rng(i).random(4000, dtype=np.float32).tobytes()
    return msg


def image_msg(i: int) -> Image:
    msg = Image()
    msg.header.frame_id = "camera"
    msg.height, msg.width, msg.encoding, msg.step = 48, 64, "rgb8", 192
    msg.data = np.random.default_rng(1000 + i).integers(0, 256, 48 * 192, dtype=np.uint8).tobytes()
    return msg


def odom_msg(i: int) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
    msg.pose.pose.position.x = 0.01 * i
    msg.pose.pose.orientation.w = 1.0
    return msg


def write_field_recording(path: Path, storage: str = "sqlite3") -> dict[str, list[tuple[int, bytes]]]:
    """3 s drive: cloud 10 Hz and image 10 Hz best-effort, odom 50 Hz reliable, plus a burst of each kind.

    Returns {topic: [(stamp, raw), ...]} in stamp order.
    """
    stored: dict[str, list[tuple[int, bytes]]] = {CLOUD: [], IMAGE: [], ODOM: []}
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic(CLOUD, "sensor_msgs/msg/PointCloud2", qos="sensor")
        bag.add_topic(IMAGE, "sensor_msgs/msg/Image", qos="sensor")
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry", qos="reliable")

        def put(topic: str, stamp: int, msg: Any) -> None:
            raw = serialize_message(msg)
            bag.write_raw(topic, stamp, raw)
            stored[topic].append((stamp, raw))

        for i in range(30):
            put(CLOUD, BASE_NS + i * 100_000_000 + 3_000_000, cloud_msg(i))
            put(IMAGE, BASE_NS + i * 100_000_000 + 7_000_000, image_msg(i))
        for i in range(150):
            put(ODOM, BASE_NS + i * 20_000_000, odom_msg(i))
        burst = BASE_NS + 1_500_000_000 + 1_000_000
        for k in range(80):  # reliable burst: 80 messages within 80 us
            put(ODOM, burst + k * 1_000, odom_msg(1000 + k))
        for k in range(12):  # best-effort burst: 12 images within 12 us
            put(IMAGE, burst + 500_000 + k * 1_000, image_msg(500 + k))
    for items in stored.values():
        items.sort()
    return stored


def same_cdr(received: bytes, sent: bytes) -> bool:
    """Received CDR equals the sent bytes; DDS may append up to 3 zero bytes to align the payload to 4."""
    extra = len(received) - len(sent)
    return 0 <= extra < 4 and received[: len(sent)] == sent and not any(received[len(sent):])


class Collector:
    """A test-process node whose raw subscriptions record (receive time, bytes) per topic."""

    def __init__(self, name: str = "collector") -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received: dict[str, list[tuple[float, bytes]]] = {}
        self.subscriptions: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def subscribe(
        self, topic: str, msg_type: type, qos: QoSProfile, key: str | None = None
    ) -> list[tuple[float, bytes]]:
        """Start collecting ``topic`` (under ``key``, default the topic name); returns the live list."""
        key = key or topic
        box: list[tuple[float, bytes]] = []

        def store(raw: bytes) -> None:
            with self._lock:
                box.append((time.monotonic(), raw))

        self.received[key] = box
        self.subscriptions[key] = self.node.create_subscription(msg_type, topic, store, qos, raw=True)
        return box

    def count(self, key: str) -> int:
        with self._lock:
            return len(self.received[key])

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        return True

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def collector():
    col = Collector()
    yield col
    col.close()


def tool_env() -> dict[str, str]:
    """Environment for tool subprocesses: this session's DDS domain, loopback only, the repo importable."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def start_tool(module: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", module, *args],
        env=tool_env(),
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finish(process: subprocess.Popen, timeout: float = 120) -> tuple[int, str, str]:
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
        pytest.fail(f"tool did not finish in {timeout} s\nstdout:\n{out}\nstderr:\n{err}")
    return process.returncode, out, err


def test_replay_process_delivers_every_message_with_clock_and_rate(tmp_path: Path, collector: Collector) -> None:
    bag_dir = tmp_path / "field"
    stored = write_field_recording(bag_dir, "mcap")
    boxes = {
        CLOUD: collector.subscribe(CLOUD, PointCloud2, BEST_EFFORT),
        IMAGE: collector.subscribe(IMAGE, Image, BEST_EFFORT),
        ODOM: collector.subscribe(ODOM, Odometry, RELIABLE),
    }
    clock_box = collector.subscribe("/clock", Clock, RELIABLE)
    summary_file = tmp_path / "summary.json"
    process = start_tool(
        "weedseg_ros.tools.replay", str(bag_dir), "--rate", "2", "--clock", "--clock-rate", "0",
        "--wait-for-subscribers", "60", "--settle", "1.0", "--summary-json", str(summary_file),
    )
    code, out, err = finish(process)
    assert code == 0, err
    expected = {topic: len(items) for topic, items in stored.items()}
    total = sum(expected.values())
    assert collector.wait_for(
        lambda: all(collector.count(t) >= n for t, n in expected.items()) and collector.count("/clock") >= total,
        timeout=20,
    ), {t: collector.count(t) for t in [*expected, "/clock"]}
    time.sleep(0.3)  # nothing extra may trickle in
    for topic, items in stored.items():
        got = [raw for _, raw in boxes[topic]]
        assert len(got) == len(items), topic
        assert all(same_cdr(g, raw) for g, (_, raw) in zip(got, items)), f"{topic}: payloads differ or reordered"

    # /clock carries exactly the message stamps, in order, one per message
    clocks = [rclpy.serialization.deserialize_message(raw, Clock).clock for _, raw in clock_box]
    clock_ns = [stamp_to_ns(c) for c in clocks]
    assert clock_ns == sorted(stamp for items in stored.values() for stamp, _ in items)

    summary = json.loads(summary_file.read_text())
    assert summary["counts"] == expected and summary["clock_messages"] == total
    assert summary["unacknowledged"] == [] and summary["interrupted"] is False
    assert all(n >= 1 for n in summary["matched"].values())
    assert "achieved rate" in out and "/odom" in out
    # timing: never earlier than the schedule (hard bound), and clearly faster than real time (loose bound)
    span = summary["bag_span_s"]
    assert span == pytest.approx((stored[ODOM][-1][0] - BASE_NS) / 1e9, abs=0.05)
    assert summary["wall_s"] >= span / 2 * 0.99
    assert 1.0 < summary["achieved_rate"] <= 2.0 * 1.01
    odom_times = [t for t, _ in boxes[ODOM]]
    assert odom_times[-1] - odom_times[0] >= 0.8 * span / 2


def test_loop_until_sigint_then_clean_exit(tmp_path: Path, collector: Collector) -> None:
    bag_dir = tmp_path / "short"
    with BagWriter(bag_dir) as bag:
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry", qos="reliable")
        for i in range(20):
            bag.write(ODOM, BASE_NS + i * 10_000_000, odom_msg(i))
    box = collector.subscribe(ODOM, Odometry, RELIABLE)
    summary_file = tmp_path / "summary.json"
    process = start_tool(
        "weedseg_ros.tools.replay", str(bag_dir), "--loop", "--wait-for-subscribers", "60", "--wait-topic", ODOM,
        "--summary-json", str(summary_file),
    )
    reached = collector.wait_for(lambda: collector.count(ODOM) >= 60 or process.poll() is not None, timeout=60)
    assert reached and process.poll() is None, "replay stopped looping on its own"
    process.send_signal(signal.SIGINT)
    code, out, err = finish(process, timeout=30)
    assert code == 0, err
    summary = json.loads(summary_file.read_text())
    assert summary["interrupted"] is True and summary["loops"] >= 2
    assert collector.wait_for(lambda: collector.count(ODOM) >= summary["counts"][ODOM], timeout=10)
    assert len(box) == summary["counts"][ODOM]  # reliable: everything published arrived
    assert "interrupted" in out


def test_in_process_replayer_remap_offset_and_qos_override(tmp_path: Path, collector: Collector) -> None:
    bag_dir = tmp_path / "field"
    stored = write_field_recording(bag_dir)
    target = "/replayed/odom"
    best_effort_box = collector.subscribe(target, Odometry, BEST_EFFORT)
    reliable_box = collector.subscribe(target, Odometry, RELIABLE, key="reliable")
    options = ReplayOptions(
        rate=4.0, topics=(ODOM,), remap={ODOM: target}, start_offset_s=1.0, qos_override="best_effort",
        wait_for_subscribers_s=30, settle_s=1.0,
    )
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("in_process_replay", context=context)
        with BagReader(bag_dir) as reader, Replayer(node, reader, options) as replayer:
            result = replayer.run()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    expected = [raw for stamp, raw in stored[ODOM] if stamp >= BASE_NS + 1_000_000_000]
    assert result.counts == {target: len(expected)}
    assert collector.wait_for(lambda: collector.count(target) >= len(expected), timeout=20)
    assert len(best_effort_box) == len(expected)
    assert all(same_cdr(got, raw) for (_, got), raw in zip(best_effort_box, expected))
    # a reliable subscriber never matches a best-effort publisher: the override took effect
    assert reliable_box == [] and collector.subscriptions["reliable"].get_publisher_count() == 0


def test_the_replay_starts_once_the_weedseg_nodes_report_its_publisher_on_their_side(tmp_path: Path) -> None:
    """A best-effort message sent before the subscriber has discovered the publisher is lost: the replay waits
    for the node's own /diagnostics to report the publisher matched (``publishers /odom``) before it starts."""
    from rclpy.parameter import Parameter

    from weedseg_ros.nodes.node import WeedsegNode

    bag_dir = tmp_path / "field"
    stored = write_field_recording(bag_dir)
    graph_context, replay_context = rclpy.Context(), rclpy.Context()
    rclpy.init(context=graph_context)
    rclpy.init(context=replay_context)
    received: list[Odometry] = []
    try:
        weedseg = WeedsegNode("weedseg_listener", context=graph_context, parameter_overrides=[
            Parameter("diagnostics.period", value=0.2), Parameter("qos.state_depth", value=DEPTH)])
        subscription = weedseg.subscribe(Odometry, ODOM, received.append, weedseg.state_qos())
        node = rclpy.create_node("reader_side_replay", context=replay_context)
        options = ReplayOptions(rate=4.0, topics=(ODOM,), qos_override="best_effort", wait_for_subscribers_s=30,
                                settle_s=0.0)
        with ros_process.spinning(node), BagReader(bag_dir) as reader, Replayer(node, reader, options) as replayer:
            # the weedseg node is not spun yet: it publishes no status, so the replay cannot know its side
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not node.count_publishers("/diagnostics"):
                time.sleep(0.05)
            assert not replayer.wait_for_subscribers(1.0, threading.Event()) and replayer.readers_pending() == [ODOM]
            with ros_process.spinning(weedseg):
                assert replayer.wait_for_subscribers(30.0, threading.Event()) and replayer.readers_pending() == []
                assert replayer.graph_readers() == {ODOM: 1} and subscription.get_publisher_count() == 1
                result = replayer.run()
                deadline = time.monotonic() + 20
                while time.monotonic() < deadline and len(received) < len(stored[ODOM]):
                    time.sleep(0.05)
        node.destroy_node()
        weedseg.destroy_node()
    finally:
        rclpy.try_shutdown(context=replay_context)
        rclpy.try_shutdown(context=graph_context)
    assert result.readers == {ODOM: 1} and "saw the publishers before the start" in result.summary()
    assert len(received) == len(stored[ODOM]) == result.counts[ODOM]


def write_bad_type_recording(path: Path) -> None:
    with BagWriter(path) as bag:
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
        bag.write(ODOM, BASE_NS, odom_msg(0))
    meta = path / "metadata.yaml"
    meta.write_text(meta.read_text().replace("nav_msgs/msg/Odometry", "no_such_pkg/msg/Thing"))


def test_wait_topic_count_waits_for_every_subscriber_of_a_shared_topic(tmp_path: Path, collector: Collector) -> None:
    """``/odom=2``: one matched subscriber is not enough; topics not listed are not waited for."""
    bag_dir = tmp_path / "field"
    write_field_recording(bag_dir)
    collector.subscribe(ODOM, Odometry, RELIABLE)
    options = ReplayOptions(wait_for_subscribers_s=30, wait_topics=replay.parse_wait_topics([f"{ODOM}=2"]), settle_s=0.0)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("wait_count_replay", context=context)
        with BagReader(bag_dir) as reader, Replayer(node, reader, options) as replayer:
            assert len(replayer.topics) > 1  # the other topics have no subscriber at all
            assert not replayer.wait_for_subscribers(2.0, threading.Event())
            collector.subscribe(ODOM, Odometry, RELIABLE, key="second")
            assert replayer.wait_for_subscribers(30.0, threading.Event())
            assert replayer.matched_subscribers()[ODOM] == 2
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert replay.parse_wait_topics(["/a", "/b=3"]) == {"/a": 1, "/b": 3}
    for bad in ("/odom=0", "/odom=x", "odom", "/odom="):
        with pytest.raises(ConfigError, match="must look like"):
            replay.parse_wait_topics([bad])
    with pytest.raises(ConfigError, match=">= 1"):
        ReplayOptions(wait_for_subscribers_s=1, wait_topics={ODOM: 0})


def test_bad_inputs_exit_2_with_a_clear_message(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    good = tmp_path / "good"
    write_field_recording(good)
    (tmp_path / "plain").mkdir()
    corrupt = tmp_path / "corrupt"
    write_field_recording(corrupt)
    (corrupt / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: [")
    bad_type = tmp_path / "bad_type"
    write_bad_type_recording(bad_type)
    empty = tmp_path / "empty"
    with BagWriter(empty) as bag:
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
    cases = [
        ([str(tmp_path / "missing")], "does not exist"),
        ([str(tmp_path / "plain")], "not a rosbag2 directory"),
        ([str(corrupt)], "corrupt"),
        ([str(bad_type)], "unknown message type 'no_such_pkg/msg/Thing'"),
        ([str(good), "--topics"], "topic list is empty"),
        ([str(good), "--topics", "/absent"], "/absent"),
        ([str(empty)], "no messages"),
        ([str(good), "--rate", "0"], "rate must be > 0"),
        ([str(good), "--remap", "odom=/x"], "remap"),
        ([str(good), "--remap", "/nope:=/x"], "/nope"),
        ([str(good), "--start-offset", "99"], "past the end"),
        ([str(good), "--wait-topic", ODOM], "needs --wait-for-subscribers"),
        ([str(good), "--wait-for-subscribers", "1", "--wait-topic", "/other"], "not replayed"),
        ([str(good), "--wait-for-subscribers", "1", "--wait-topic", f"{ODOM}=0"], "must look like /topic or /topic=N"),
        ([str(good), "--remap", f"{CLOUD}:=/same", f"{IMAGE}:=/same"], "one name"),
    ]
    for argv, text in cases:
        assert replay.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "replay: error:" in err and text in err, (argv, err)
    assert cli.main(["replay", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_module_entry_point_exit_code(tmp_path: Path) -> None:
    code, out, err = finish(start_tool("weedseg_ros.tools.replay", str(tmp_path / "missing")), timeout=60)
    assert code == 2 and "does not exist" in err
    code, out, err = finish(start_tool("weedseg_ros.tools.replay", "--help"), timeout=60)
    assert code == 0 and "--qos-override" in out and "--wait-for-subscribers" in out


def _in_process(options: ReplayOptions, bag_dir: Path, name: str, stop_after_s: float | None = None):
    """Run a Replayer in its own context; (result or the raised exception, skipped topics)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node(name, context=context)
        try:
            with BagReader(bag_dir) as reader, Replayer(node, reader, options) as replayer:
                stop = threading.Event()
                if stop_after_s is not None:
                    timer = threading.Timer(stop_after_s, stop.set)
                    timer.daemon = True
                    timer.start()
                try:
                    return replayer.run(stop), replayer.skipped
                except Exception as err:  # noqa: BLE001 - the test inspects it
                    return err, replayer.skipped
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_topics_of_types_not_installed_are_skipped_unless_asked_for(tmp_path: Path, capfd) -> None:
    from std_msgs.msg import String

    bag_dir = tmp_path / "vendor"
    with BagWriter(bag_dir) as bag:
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
        bag.add_topic("/vendor/yield", "std_msgs/msg/String")
        for i in range(5):
            bag.write(ODOM, BASE_NS + i * 10_000_000, odom_msg(i))
            bag.write("/vendor/yield", BASE_NS + i * 10_000_000 + 1, String(data="x"))
    meta = bag_dir / "metadata.yaml"
    meta.write_text(meta.read_text().replace("std_msgs/msg/String", "agro_msgs/msg/Yield"))
    result, skipped = _in_process(ReplayOptions(rate=10.0), bag_dir, "vendor_replay")
    assert list(skipped) == ["/vendor/yield"] and "agro_msgs" in skipped["/vendor/yield"]
    assert result.counts == {ODOM: 5}
    err = capfd.readouterr().err
    assert "not replaying ['/vendor/yield']" in err and "no subscriber matched yet on ['/odom']" in err
    assert replay.main([str(bag_dir), "--topics", "/vendor/yield"]) == 2  # asked for by name: an error


def test_a_start_offset_past_the_selected_topics_is_an_error_not_an_endless_loop(tmp_path: Path) -> None:
    from std_msgs.msg import String

    bag_dir = tmp_path / "short_odom"
    with BagWriter(bag_dir) as bag:
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
        bag.add_topic("/late", "std_msgs/msg/String")
        for i in range(10):
            bag.write(ODOM, BASE_NS + i * 10_000_000, odom_msg(i))  # /odom ends at 0.09 s ...
        bag.write("/late", BASE_NS + 5_000_000_000, String(data="x"))  # ... the recording at 5 s
    options = ReplayOptions(topics=(ODOM,), start_offset_s=2.0, loop=True)
    outcome, _ = _in_process(options, bag_dir, "offset_replay", stop_after_s=10.0)
    # An error, not a stop by the 10 s guard: the looped replay did not spin on an empty selection.
    assert isinstance(outcome, Exception) and "no message of ['/odom'] at or after the start offset" in str(outcome)


def test_clock_ticks_through_a_gap_between_messages(tmp_path: Path) -> None:
    """use_sim_time timers must not freeze while the recording has no message: /clock ticks at --clock-rate."""
    bag_dir = tmp_path / "gap"
    with BagWriter(bag_dir) as bag:
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
        bag.write(ODOM, BASE_NS, odom_msg(0))
        bag.write(ODOM, BASE_NS + 1_000_000_000, odom_msg(1))  # 1 s without a message
    context = rclpy.Context()
    rclpy.init(context=context)
    ticks: list[int] = []
    try:
        node = rclpy.create_node("clock_replay", context=context)
        listener = rclpy.create_node("clock_listener", context=context)
        listener.create_subscription(Clock, "/clock", lambda m: ticks.append(stamp_to_ns(m.clock)),
                                     QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        listener.create_subscription(Odometry, ODOM, lambda m: None, QoSProfile(depth=10))  # what the replay waits for
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(listener)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        options = ReplayOptions(rate=2.0, clock=True, clock_rate=20.0, wait_for_subscribers_s=30, settle_s=0.5)
        with BagReader(bag_dir) as reader, Replayer(node, reader, options) as replayer:
            result = replayer.run()
        deadline = time.monotonic() + 10
        while len(ticks) < result.clock_messages and time.monotonic() < deadline:
            time.sleep(0.05)
        executor.shutdown()
        node.destroy_node()
        listener.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert result.counts == {ODOM: 2}
    assert 7 <= result.clock_messages - 2 <= 11  # 0.5 s of wall time at 20 Hz between the two messages
    assert ticks[0] == BASE_NS and ticks[-1] == BASE_NS + 1_000_000_000 and ticks == sorted(ticks)
    assert len(ticks) == result.clock_messages


def test_namespace_prefixes_every_output_topic_after_remapping(tmp_path: Path) -> None:
    """--namespace /robot1 feeds a graph started with __ns:=/robot1 (whose inputs are /robot1/lidar/points, ...);
    the tool's own --remap is not handed to rcl as a ROS remapping of its publishers."""
    bag_dir = tmp_path / "field"
    write_field_recording(bag_dir)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("namespace_replay", context=context)
        options = ReplayOptions(remap={ODOM: "/wheel/odom"}, namespace="robot1")
        with BagReader(bag_dir) as reader, Replayer(node, reader, options) as replayer:
            assert replayer.output[ODOM] == "/wheel/odom"  # a remap target is used as given
            assert {t: o for t, o in replayer.output.items() if t != ODOM} == {t: "/robot1" + t for t in replayer.output if t != ODOM}
            assert {p.topic_name for p in node.publishers} >= set(replayer.output.values())
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_the_tools_own_arguments_are_not_taken_for_ros_remapping_rules(monkeypatch) -> None:
    """rclpy.init() without args hands sys.argv to rcl, which reads `--remap /odom:=/x` as an old-style
    remapping rule of the tool's own node: the replay would then publish /odom on /x a second time over."""
    from std_msgs.msg import String

    from weedseg_ros.tools.ros_process import ros_node

    monkeypatch.setattr(sys, "argv", ["replay", "bag", "--remap", "/odom:=/elsewhere"])
    with ros_node("argv_probe") as node:
        assert node.create_publisher(String, "/odom", 1).topic_name == "/odom"
