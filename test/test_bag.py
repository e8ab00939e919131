"""BagWriter / BagReader: bit-exact round trips, metadata as rosbag2 writes it, old versions, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML
from sensor_msgs.msg import Image, PointCloud2, PointField

from weedseg_ros.bag.qos import INFINITE_NS, QOS_PRESETS
from weedseg_ros.bag.reader import BagMessage, BagReader
from weedseg_ros.bag.types import _TypeCatalogue, message_class, msgtype_of
from weedseg_ros.bag.writer import BagWriter
from weedseg_ros.errors import BagError

CLOUD = "/lidar/points"
IMAGE = "/camera/image_raw"
ODOM = "/odom"


def make_cloud(seed: int) -> PointCloud2:
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(50, 4)).astype(np.float32)
    msg = PointCloud2()
    msg.header.frame_id = "lidar"
    msg.header.stamp.sec = 1000 + seed
    msg.height, msg.width = 1, 50
    msg.fields = [PointField(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyzi")]
    msg.point_step, msg.row_step = 16, 16 * 50
    msg.data = points.tobytes()
    msg.is_dense = True
    return msg


def make_image(seed: int) -> Image:
    rng = np.random.default_rng(seed)
    msg = Image()
    msg.header.frame_id = "camera"
    msg.height, msg.width, msg.encoding, msg.step = 4, 6, "rgb8", 18
    msg.data = rng.integers(0, 256, size=72, dtype=np.uint8).tobytes()
    return msg


def make_odom(seed: int) -> Odometry:
    msg = Odometry()
    msg.header.frame_id = "odom"
    msg.child_frame_id = "base_link"
    msg.pose.pose.position.x = 0.25 * seed
    msg.pose.pose.orientation.w = 1.0
    msg.pose.covariance[0] = 0.01 * (seed + 1)
    return msg


def write_sample(path: Path, storage: str) -> dict[str, list[tuple[int, object, bytes | None]]]:
    """A recording with three types, written out of stamp order.

    Returns (stamp, message, stored raw bytes) per topic.  rclpy leaves CDR padding bytes
    unspecified, so two serialisations of one message may differ there: bit-exactness is checked
    against the bytes handed to ``write_raw``; the ``write`` path (odometry) is checked by decoding.
    """
    written: dict[str, list[tuple[int, object, bytes | None]]] = {CLOUD: [], IMAGE: [], ODOM: []}
    with BagWriter(path, storage=storage) as bag:
        bag.add_topic(CLOUD, "sensor_msgs/msg/PointCloud2", qos="sensor")
        bag.add_topic(IMAGE, "sensor_msgs/msg/Image", qos="sensor")
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry", qos="reliable")
        for i in range(10):
            base = 1_000_000_000 + (9 - i) * 100_000_000  # descending: the reader must sort
            for offset, (topic, factory) in enumerate(((CLOUD, make_cloud), (IMAGE, make_image), (ODOM, make_odom))):
                stamp, msg = base + offset, factory(i)
                if topic == ODOM:
                    bag.write(topic, stamp, msg)
                    written[topic].append((stamp, msg, None))
                else:
                    raw = serialize_message(msg)
                    bag.write_raw(topic, stamp, raw)
                    written[topic].append((stamp, msg, raw))
        assert bag.message_counts == {CLOUD: 10, IMAGE: 10, ODOM: 10}
    return written


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_round_trip_is_bit_exact_and_stamp_ordered(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "rec"
    written = write_sample(path, storage)
    with BagReader(path) as bag:
        assert bag.storage == storage
        assert bag.topics == {
            CLOUD: "sensor_msgs/msg/PointCloud2",
            IMAGE: "sensor_msgs/msg/Image",
            ODOM: "nav_msgs/msg/Odometry",
        }
        assert bag.message_count == 30
        assert bag.message_counts == {CLOUD: 10, IMAGE: 10, ODOM: 10}
        all_stamps = [item[0] for items in written.values() for item in items]
        assert bag.start_ns == min(all_stamps)
        assert bag.end_ns == max(all_stamps)
        assert bag.duration_ns == max(all_stamps) - min(all_stamps)
        messages = list(bag.messages())
        assert len(messages) == 30
        stamps = [m.stamp_ns for m in messages]
        assert stamps == sorted(stamps)
        for topic, items in written.items():
            got = [m for m in messages if m.topic == topic]
            expected = sorted(items, key=lambda item: item[0])
            assert [m.stamp_ns for m in got] == [item[0] for item in expected]
            for message, (_, original, raw) in zip(got, expected):
                assert isinstance(message, BagMessage)
                if raw is not None:
                    assert message.raw == raw
                decoded = bag.decode(message)
                assert type(decoded) is type(original)
                assert decoded == original
        assert bag.qos[CLOUD].reliability == ReliabilityPolicy.BEST_EFFORT
        assert bag.qos[ODOM].reliability == ReliabilityPolicy.RELIABLE
        assert all(m.qos is bag.qos[m.topic] for m in messages)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_write_raw_stores_bytes_unchanged(tmp_path: Path, storage: str) -> None:
    raw = serialize_message(make_cloud(3))
    with BagWriter(tmp_path / "raw", storage=storage) as bag:
        bag.add_topic(CLOUD, "sensor_msgs/msg/PointCloud2")
        bag.write_raw(CLOUD, 42, memoryview(raw))
    with BagReader(tmp_path / "raw") as bag:
        (message,) = bag.messages()
        assert message.raw == raw and message.stamp_ns == 42
        assert bag.decode(message) == make_cloud(3)


def test_topic_and_time_filters(tmp_path: Path) -> None:
    path = tmp_path / "rec"
    write_sample(path, "sqlite3")
    with BagReader(path) as bag:
        odom_only = list(bag.messages([ODOM]))
        assert {m.topic for m in odom_only} == {ODOM} and len(odom_only) == 10
        start = bag.start_ns + 500_000_000
        late = list(bag.messages(topics=[CLOUD, IMAGE], start_ns=start))
        assert late and all(m.stamp_ns >= start and m.topic != ODOM for m in late)
        window = list(bag.messages(start_ns=start, stop_ns=start + 200_000_000))
        assert window and all(start <= m.stamp_ns < start + 200_000_000 for m in window)
        with pytest.raises(BagError, match="empty"):
            bag.messages([])
        with pytest.raises(BagError, match=r"/nope.*not in"):
            bag.messages([ODOM, "/nope"])


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_qos_edited_in_metadata_still_reads_and_replays_with_the_edit(tmp_path: Path, storage: str) -> None:
    """Teams edit a topic's offered QoS in metadata.yaml to change how it replays: its messages must still come."""
    path = tmp_path / "rec"
    write_sample(path, storage)
    with BagReader(path) as bag:
        before = [m.raw for m in bag.messages([ODOM])]
        assert bag.qos[ODOM].reliability == ReliabilityPolicy.RELIABLE
    meta = path / "metadata.yaml"
    text = meta.read_text()
    head, odom, tail = text.partition(f"name: {ODOM}")
    assert odom and "reliability: reliable" in tail
    meta.write_text(head + odom + tail.replace("reliability: reliable", "reliability: best_effort", 1))
    with BagReader(path) as bag:
        assert bag.qos[ODOM].reliability == ReliabilityPolicy.BEST_EFFORT
        assert [m.raw for m in bag.messages([ODOM])] == before


def test_metadata_matches_ros2_bag_record_jazzy(tmp_path: Path) -> None:
    path = tmp_path / "rec"
    write_sample(path, "mcap")
    info = YAML(typ="safe").load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    by_name = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    cloud = by_name[CLOUD]["topic_metadata"]
    assert by_name[CLOUD]["message_count"] == 10
    assert cloud["type_description_hash"] == get_typestore(Stores.ROS2_JAZZY).hash_rihs01(cloud["type"])
    (profile,) = cloud["offered_qos_profiles"]
    assert profile["reliability"] == "best_effort" and profile["durability"] == "volatile"
    assert profile["history"] == "unknown" and profile["depth"] == 0
    assert profile["liveliness"] == "automatic"
    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
        assert profile[key] == {"sec": 9223372036, "nsec": 854775807}
    assert by_name[ODOM]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"


def test_offered_profiles_round_trip(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "q") as bag:
        bag.add_topic("/latched", "nav_msgs/msg/Odometry", qos="latched")
        bag.add_topic("/mixed", "nav_msgs/msg/Odometry", qos=[bag_qos("sensor"), bag_qos("reliable")])
    with BagReader(tmp_path / "q") as bag:
        (latched,) = bag.offered_qos["/latched"]
        assert latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert latched.history == HistoryPolicy.UNKNOWN
        assert latched.deadline.nanoseconds == INFINITE_NS
        assert bag.qos["/latched"].durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert bag.qos["/latched"].reliability == ReliabilityPolicy.RELIABLE
        assert len(bag.offered_qos["/mixed"]) == 2
        # one best-effort publisher among the recorded ones: replay best-effort, like rosbag2's player
        assert bag.qos["/mixed"].reliability == ReliabilityPolicy.BEST_EFFORT
        assert bag.qos["/mixed"].depth >= 1000
        assert bag.message_count == 0 and bag.duration_ns == 0 and list(bag.messages()) == []


def bag_qos(name: str) -> QoSProfile:
    """A named offered profile of the writer."""
    return QOS_PRESETS[name]


def _legacy_qos_string(reliability: int) -> str:
    """offered_qos_profiles as Humble/Iron ``ros2 bag record`` wrote it: a YAML string, int enums."""
    infinite = "\n    sec: 9223372036\n    nsec: 854775807"
    return (
        f"- history: 3\n  depth: 0\n  reliability: {reliability}\n  durability: 2\n"
        f"  deadline:{infinite}\n  lifespan:{infinite}\n  liveliness: 1\n"
        f"  liveliness_lease_duration:{infinite}\n  avoid_ros_namespace_conventions: false"
    )


@pytest.mark.parametrize("version", [4, 5, 6, 7])
def test_reads_older_metadata_versions(tmp_path: Path, version: int) -> None:
    """Rewrite a bag's metadata the way older rosbag2 releases wrote it, then read it back."""
    path = tmp_path / "old"
    written = write_sample(path, "sqlite3")
    yaml = YAML(typ="safe")
    meta = yaml.load((path / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["version"] = version
    del info["ros_distro"]
    if version < 6:
        del info["custom_data"]
    if version < 5:
        del info["files"]
    for topic in info["topics_with_message_count"]:
        metadata = topic["topic_metadata"]
        metadata["offered_qos_profiles"] = _legacy_qos_string(2 if metadata["name"] != ODOM else 1)
        if version < 7:
            del metadata["type_description_hash"]
    with (path / "metadata.yaml").open("w") as stream:
        yaml.dump(meta, stream)
    with BagReader(path) as bag:
        assert bag.message_count == 30
        assert bag.qos[CLOUD].reliability == ReliabilityPolicy.BEST_EFFORT
        assert bag.qos[ODOM].reliability == ReliabilityPolicy.RELIABLE
        odom = [bag.decode(m) for m in bag.messages([ODOM])]
        assert odom == [item[1] for item in sorted(written[ODOM], key=lambda item: item[0])]


def test_reads_version_8_written_by_rosbags(tmp_path: Path) -> None:
    """Version 8 (Iron) stores QoS as a string with numeric enums; written here by rosbags itself."""
    store = get_typestore(Stores.ROS2_JAZZY)
    infinite = QosTime(9223372036, 854775807)
    qos = Qos(
        QosHistory.UNKNOWN, 0, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
        infinite, infinite, QosLiveliness.AUTOMATIC, infinite, False,
    )
    raw = serialize_message(make_cloud(1))
    with Writer(tmp_path / "v8", version=8) as writer:
        connection = writer.add_connection(
            CLOUD, "sensor_msgs/msg/PointCloud2", typestore=store, offered_qos_profiles=[qos]
        )
        writer.write(connection, 5, raw)
    assert "reliability: 2" in (tmp_path / "v8" / "metadata.yaml").read_text()
    with BagReader(tmp_path / "v8") as bag:
        (message,) = bag.messages()
        assert message.raw == raw
        assert bag.qos[CLOUD].reliability == ReliabilityPolicy.BEST_EFFORT


def test_reads_split_recording_in_stamp_order(tmp_path: Path) -> None:
    """Two storage files whose stamps interleave (as after a split): messages come out merged."""
    parts = []
    for part in range(2):
        with BagWriter(tmp_path / f"part{part}") as bag:
            bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
            for i in range(5):
                bag.write(ODOM, 100 + 10 * i + part, make_odom(2 * i + part))
        parts.append(tmp_path / f"part{part}")
    merged = tmp_path / "split"
    merged.mkdir()
    yaml = YAML(typ="safe")
    meta = yaml.load((parts[0] / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    for part in parts:
        shutil.copy(part / f"{part.name}.db3", merged / f"{part.name}.db3")
    info["relative_file_paths"] = [f"{p.name}.db3" for p in parts]
    info["message_count"] = 10
    info["duration"]["nanoseconds"] = 41
    info["topics_with_message_count"][0]["message_count"] = 10
    with (merged / "metadata.yaml").open("w") as stream:
        yaml.dump(meta, stream)
    with BagReader(merged) as bag:
        messages = list(bag.messages())
        assert [m.stamp_ns for m in messages] == sorted(100 + 10 * i + p for i in range(5) for p in range(2))
        assert [bag.decode(m) for m in messages] == [make_odom(k) for k in range(10)]


def test_definition_rebuilt_from_rclpy_matches_jazzy_hash() -> None:
    """For types the Jazzy store lacks, the writer rebuilds the definition from rclpy; same RIHS01 hash."""
    jazzy = _TypeCatalogue(Stores.ROS2_JAZZY)
    rebuilt = _TypeCatalogue(Stores.EMPTY)
    for msgtype in ("nav_msgs/msg/Odometry", "sensor_msgs/msg/CameraInfo", "visualization_msgs/msg/MarkerArray"):
        jazzy_def, jazzy_hash = jazzy.definition(msgtype)
        rebuilt_def, rebuilt_hash = rebuilt.definition(msgtype)
        assert rebuilt_hash == jazzy_hash
        assert rebuilt_def.splitlines()[0] == jazzy_def.splitlines()[0]


def test_message_class_and_msgtype() -> None:
    assert message_class("sensor_msgs/msg/PointCloud2") is PointCloud2
    assert msgtype_of(Odometry()) == "nav_msgs/msg/Odometry"
    assert msgtype_of(Image) == "sensor_msgs/msg/Image"
    with pytest.raises(BagError, match="not installed"):
        message_class("no_such_pkg/msg/Thing")
    with pytest.raises(BagError, match="has no message"):
        message_class("sensor_msgs/msg/NoSuchType")
    with pytest.raises(BagError, match="form"):
        message_class("sensor_msgs/PointCloud2")
    with pytest.raises(BagError, match="not a generated ROS message"):
        msgtype_of(42)


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="storage"):
        BagWriter(tmp_path / "x", storage="rosbag1")
    existing = tmp_path / "exists"
    existing.mkdir()
    with pytest.raises(BagError, match="exists"):
        BagWriter(existing).open()
    with BagWriter(tmp_path / "w") as bag:
        with pytest.raises(BagError, match="unknown message type"):
            bag.add_topic("/t", "no_such_pkg/msg/Thing")
        with pytest.raises(BagError, match="qos"):
            bag.add_topic("/t", "nav_msgs/msg/Odometry", qos="fast")
        with pytest.raises(BagError, match="absolute"):
            bag.add_topic("relative", "nav_msgs/msg/Odometry")
        bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
        with pytest.raises(BagError, match="already"):
            bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
        with pytest.raises(BagError, match="holds nav_msgs/msg/Odometry"):
            bag.write(ODOM, 1, make_cloud(0))
        with pytest.raises(BagError, match="not added"):
            bag.write("/other", 1, make_odom(0))
        with pytest.raises(BagError, match="stamp_ns"):
            bag.write(ODOM, -5, make_odom(0))
        with pytest.raises(BagError, match="stamp_ns"):
            bag.write(ODOM, 1.5, make_odom(0))
        with pytest.raises(BagError, match="CDR"):
            bag.write_raw(ODOM, 1, b"")
        bag.write(ODOM, 7, make_odom(0))
    with pytest.raises(BagError, match="not open"):
        bag.write(ODOM, 8, make_odom(0))
    with BagReader(tmp_path / "w") as reader:
        assert reader.message_count == 1  # the failed writes left the recording valid


def test_reader_errors_name_the_problem(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "missing").open()
    (tmp_path / "plain").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 directory"):
        BagReader(tmp_path / "plain").open()
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match="neither"):
        BagReader(tmp_path / "notes.txt").open()

    killed = tmp_path / "killed"  # a recording stopped before it wrote metadata.yaml
    write_sample(killed, "sqlite3")
    (killed / "metadata.yaml").unlink()
    with pytest.raises(BagError, match=r"pass one of them .*killed\.db3") as info:
        BagReader(killed).open()
    single = Path(str(info.value).split("pass one of them (")[1].split(")")[0])
    with BagReader(single) as reader:  # the storage file alone reads
        assert reader.message_count > 0

    garbled = tmp_path / "garbled"
    write_sample(garbled, "sqlite3")
    (garbled / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n  : :")
    with pytest.raises(BagError, match="corrupt"):
        BagReader(garbled).open()

    keyless = tmp_path / "keyless"
    write_sample(keyless, "sqlite3")
    (keyless / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 9\n")
    with pytest.raises(BagError, match="corrupt"):
        BagReader(keyless).open()

    lost = tmp_path / "lost"
    write_sample(lost, "mcap")
    (lost / "lost.mcap").unlink()
    with pytest.raises(BagError, match="corrupt"):
        BagReader(lost).open()


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_damaged_storage_raises_bag_error(tmp_path: Path, storage: str) -> None:
    path = tmp_path / "dmg"
    write_sample(path, storage)
    (data_file,) = [p for p in path.iterdir() if p.suffix in (".db3", ".mcap")]
    data = data_file.read_bytes()
    data_file.write_bytes(data[: len(data) // 3] + b"\x00garbage" * 64)
    with pytest.raises(BagError, match="corrupt"):
        with BagReader(path) as bag:
            for _ in bag.messages():
                pass


def test_decode_refuses_bytes_of_another_type(tmp_path: Path) -> None:
    message = BagMessage(ODOM, 1, "sensor_msgs/msg/Image", b"\x00\x01\x00\x00\x05", bag_qos("reliable"))
    with pytest.raises(BagError, match="cannot be deserialised"):
        BagReader(tmp_path).decode(message)
    unknown = BagMessage(ODOM, 1, "no_such_pkg/msg/Thing", serialize_message(make_odom(0)), bag_qos("reliable"))
    with pytest.raises(BagError, match="unknown message type"):
        BagReader(tmp_path).decode(unknown)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_writer_and_reader_work_from_other_threads(tmp_path: Path, storage: str) -> None:
    """sqlite3 handles are thread-bound; subscription callbacks and replay threads must still work."""
    import threading

    path = tmp_path / "threads"
    raws = {f"/t{k}": [serialize_message(make_odom(100 * k + i)) for i in range(50)] for k in range(3)}
    with BagWriter(path, storage=storage) as bag:

        def produce(topic: str) -> None:
            bag.add_topic(topic, "nav_msgs/msg/Odometry")
            for i, raw in enumerate(raws[topic]):
                bag.write_raw(topic, 1_000 + i, raw)

        threads = [threading.Thread(target=produce, args=(topic,)) for topic in raws]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        bag.flush()
        assert bag.message_counts == {topic: 50 for topic in raws}
    with BagReader(path) as bag:
        results: dict[str, list[bytes]] = {}

        def consume(topic: str) -> None:
            results[topic] = [m.raw for m in bag.messages([topic])]

        threads = [threading.Thread(target=consume, args=(topic,)) for topic in raws]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert results == raws


def test_recording_stays_valid_when_the_with_body_fails(tmp_path: Path) -> None:
    path = tmp_path / "failed"
    with pytest.raises(RuntimeError, match="boom"):
        with BagWriter(path) as bag:
            bag.add_topic(ODOM, "nav_msgs/msg/Odometry")
            bag.write(ODOM, 5, make_odom(1))
            raise RuntimeError("boom")
    with BagReader(path) as bag:
        assert [bag.decode(m) for m in bag.messages()] == [make_odom(1)]


def test_small_write_queue_applies_back_pressure_and_keeps_everything(tmp_path: Path) -> None:
    """A queue of ~2 messages: the producer waits for the disk; nothing is lost or reordered."""
    raws = [serialize_message(make_cloud(i)) for i in range(40)]
    with BagWriter(tmp_path / "bp", max_queued_bytes=2 * len(raws[0])) as bag:
        bag.add_topic(CLOUD, "sensor_msgs/msg/PointCloud2")
        for i, raw in enumerate(raws):
            bag.write_raw(CLOUD, 10 + i, raw)
    with BagReader(tmp_path / "bp") as bag:
        assert [m.raw for m in bag.messages()] == raws
    with pytest.raises(BagError, match="max_queued_bytes"):
        BagWriter(tmp_path / "never", max_queued_bytes=0)
