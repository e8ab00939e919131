"""Record tool: what another process publishes ends up in a valid bag, complete, CDR unchanged, with QoS."""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import rclpy
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from test_replay import (
    CLOUD,
    IMAGE,
    ODOM,
    BEST_EFFORT,
    RELIABLE,
    Collector,
    collector,  # noqa: F401  (pytest fixture)
    finish,
    odom_msg,
    same_cdr,
    start_tool,
    write_field_recording,
)

from weedseg_ros.bag.reader import BagReader
from weedseg_ros.bag.writer import BagWriter
from weedseg_ros.tools import cli, record
from weedseg_ros.tools.record import Recorder, RecordOptions, RecordResult


def test_record_process_captures_a_replay_process_completely(tmp_path: Path) -> None:
    """Publisher (replay) and recorder are both separate processes; stop by SIGINT; everything is there."""
    source = tmp_path / "source"
    stored = write_field_recording(source, "sqlite3")
    out = tmp_path / "recorded"
    summary_file = tmp_path / "record.json"
    recorder = start_tool(
        "weedseg_ros.tools.record", "--out", str(out), "--topics", CLOUD, IMAGE, "odom",
        "--storage", "mcap", "--summary-json", str(summary_file),
    )
    player = start_tool(
        "weedseg_ros.tools.replay", str(source), "--rate", "2", "--wait-for-subscribers", "60", "--settle", "1.0",
    )
    code, out_text, err = finish(player)
    assert code == 0, err
    assert "not acknowledged" not in out_text
    time.sleep(1.0)  # best-effort data in flight
    recorder.send_signal(signal.SIGINT)
    code, rec_out, rec_err = finish(recorder, timeout=30)
    assert code == 0, rec_err
    summary = json.loads(summary_file.read_text())
    assert summary["counts"] == {t: len(items) for t, items in stored.items()}
    assert summary["never_seen"] == [] and summary["errors"] == []
    with BagReader(out) as bag:
        assert bag.storage == "mcap"
        assert bag.topics == {
            CLOUD: "sensor_msgs/msg/PointCloud2",
            IMAGE: "sensor_msgs/msg/Image",
            ODOM: "nav_msgs/msg/Odometry",
        }
        for topic, items in stored.items():
            got = list(bag.messages([topic]))
            assert len(got) == len(items), topic
            assert all(same_cdr(m.raw, raw) for m, (_, raw) in zip(got, items)), topic
        # the offered QoS of the replay's publishers, as the graph reported it
        assert [p.reliability for p in bag.offered_qos[CLOUD]] == [ReliabilityPolicy.BEST_EFFORT]
        assert [p.reliability for p in bag.offered_qos[ODOM]] == [ReliabilityPolicy.RELIABLE]
        assert bag.qos[IMAGE].reliability == ReliabilityPolicy.BEST_EFFORT
        # receive stamps: increasing, spanning about the replayed time (3 s at rate 2)
        stamps = [m.stamp_ns for m in bag.messages([ODOM])]
        assert stamps == sorted(stamps)
        assert (stamps[-1] - stamps[0]) / 1e9 >= 0.8 * 1.5


def test_duration_stops_the_recorder_and_the_bag_is_valid(tmp_path: Path, collector: Collector) -> None:
    out = tmp_path / "timed"
    publisher = collector.node.create_publisher(Odometry, "/timed/odom", RELIABLE)
    sent: list[int] = []
    running = threading.Event()
    running.set()

    def publish() -> None:
        i = 0
        while running.is_set():
            if publisher.get_subscription_count() > 0:
                publisher.publish(odom_msg(i))
                sent.append(i)
                i += 1
            time.sleep(0.02)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        process = start_tool(
            "weedseg_ros.tools.record", "-o", str(out), "--topics", "/timed/odom", "/never/published",
            "--duration", "4",
        )
        code, text, err = finish(process, timeout=90)
    finally:
        running.clear()
        thread.join(timeout=5)
    assert code == 0, err
    assert "never published: ['/never/published']" in text
    with BagReader(out) as bag:
        assert list(bag.topics) == ["/timed/odom"]
        xs = [deserialize_message(m.raw, Odometry).pose.pose.position.x for m in bag.messages()]
    assert len(xs) >= 5, "recorder subscribed but received almost nothing in 4 s"
    # reliable and in order: a contiguous run of what was sent
    first = round(xs[0] / 0.01)
    assert xs == [odom_msg(first + k).pose.pose.position.x for k in range(len(xs))]


def test_in_process_recorder_with_external_executor(tmp_path: Path, collector: Collector) -> None:
    """The Python API: the caller's executor (here the collector's) spins the node the recorder uses."""
    source = tmp_path / "source"
    stored = write_field_recording(source)
    out = tmp_path / "api"
    with BagWriter(out) as writer, Recorder(collector.node, writer, RecordOptions(topics=(ODOM, CLOUD))) as rec:
        player = start_tool(
            "weedseg_ros.tools.replay", str(source), "--rate", "4", "--topics", ODOM, CLOUD,
            "--wait-for-subscribers", "60", "--settle", "1.0",
        )
        code, _, err = finish(player)
        assert code == 0, err
        assert collector.wait_for(
            lambda: writer.message_counts.get(CLOUD, 0) >= len(stored[CLOUD])
            and writer.message_counts.get(ODOM, 0) >= len(stored[ODOM]),
            timeout=20,
        ), writer.message_counts
        result = rec.result()
    assert result.counts == {ODOM: len(stored[ODOM]), CLOUD: len(stored[CLOUD])}
    with BagReader(out) as bag:
        assert bag.message_counts == result.counts
        odom = list(bag.messages([ODOM]))
        assert all(same_cdr(m.raw, raw) for m, (_, raw) in zip(odom, stored[ODOM]))


def test_bad_record_options_exit_2(tmp_path: Path, capsys) -> None:
    existing = tmp_path / "exists"
    existing.mkdir()
    assert record.main(["--out", str(existing), "--topics", "/odom"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert record.main(["--out", str(tmp_path / "a"), "--topics"]) == 2
    assert "topic list is empty" in capsys.readouterr().err
    assert record.main(["--out", str(tmp_path / "b"), "--topics", "/odom", "--duration", "-1"]) == 2
    assert "duration" in capsys.readouterr().err
    assert cli.main(["record", "--out", str(existing), "--topics", "/odom"]) == 2
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    try:
        record.main(["--out", str(tmp_path / "c"), "--topics", "/odom", "--storage", "rosbag1"])
    except SystemExit as exit_:
        assert exit_.code == 2
    else:
        raise AssertionError("argparse accepted an unknown storage")


def test_record_api_stops_on_event_and_reports_unpublished_topics(tmp_path: Path) -> None:
    """record(): a silent publisher's topic is added (with its QoS), a topic nobody offers is reported."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("record_unit", context=context)
        stop = threading.Event()
        timer = node.create_timer(1.0, stop.set)
        publisher = node.create_publisher(Odometry, "/unit/odom", QoSProfile(depth=10))
        result = record.record(node, tmp_path / "unit", RecordOptions(topics=("/unit/odom", "/unit/none")), stop=stop)
        node.destroy_timer(timer)
        node.destroy_publisher(publisher)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert result.types == {"/unit/odom": "nav_msgs/msg/Odometry"}
    assert result.never_seen == ["/unit/none"]
    with BagReader(tmp_path / "unit") as bag:
        assert bag.topics == {"/unit/odom": "nav_msgs/msg/Odometry"} and bag.message_count == 0


def _record_best_effort_publisher(tmp_path: Path, name: str, qos: str) -> tuple[RecordResult, list]:
    """Record 2 s of a best-effort 50 Hz publisher on the same node (spun by record())."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node(f"record_{name}", context=context)
        stop = threading.Event()
        stopper = node.create_timer(2.0, stop.set)
        publisher = node.create_publisher(Odometry, "/be/odom", BEST_EFFORT)
        ticker = node.create_timer(0.02, lambda: publisher.publish(odom_msg(1)))
        result = record.record(node, tmp_path / name, RecordOptions(topics=("/be/odom",), qos=qos), stop=stop)
        for timer in (stopper, ticker):
            node.destroy_timer(timer)
        node.destroy_publisher(publisher)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    with BagReader(tmp_path / name) as bag:
        offered = [p.reliability for p in bag.offered_qos["/be/odom"]]
    return result, offered


def test_qos_option_decides_the_subscription_reliability(tmp_path: Path) -> None:
    auto, offered = _record_best_effort_publisher(tmp_path, "auto", "auto")
    assert offered == [ReliabilityPolicy.BEST_EFFORT]
    assert auto.counts["/be/odom"] > 0  # auto follows the publisher: best-effort subscription
    forced, offered = _record_best_effort_publisher(tmp_path, "forced", "reliable")
    assert offered == [ReliabilityPolicy.BEST_EFFORT]
    assert forced.counts == {"/be/odom": 0}  # a reliable subscription never matches a best-effort publisher
