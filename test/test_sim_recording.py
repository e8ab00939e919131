"""Simulated recordings: rosbag2 read back with rosbags, topic counts, QoS, messages, calibration, CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from weedseg_ros.bag.types import message_class
from weedseg_ros.core.labels import NO_LABEL
from weedseg_ros.errors import BagError
from weedseg_ros.msgs.camera_info import camera_info_to_model
from weedseg_ros.msgs.geometry import pose_to_matrix
from weedseg_ros.msgs.image import image_to_array, image_to_rgb
from weedseg_ros.msgs.pointcloud2 import cloud_to_array
from weedseg_ros.msgs.time import stamp_to_ns
from weedseg_ros.sim.config import config_from_dict, sim_config
from weedseg_ros.sim.recording import simulate_recording
from weedseg_ros.sim.simulator import Simulator
from weedseg_ros.tools import simulate as simulate_tool


def short_config(sensor: str = "vlp16", seconds: float = 1.0):
    config = sim_config("boxwood", sensor, seconds=seconds, seed=9, day=2, length=6.0)
    return dataclasses.replace(config, camera=dataclasses.replace(config.camera, width=160, height=120))


def read_all(path: Path) -> dict[str, list[tuple[int, object, str]]]:
    """{topic: [(bag time, message, msgtype)]} decoded with rclpy from the raw CDR rosbags returns."""
    out: dict[str, list] = {}
    with Reader(path) as reader:
        for connection, bag_time, raw in reader.messages():
            msg = deserialize_message(raw, message_class(connection.msgtype))
            out.setdefault(connection.topic, []).append((bag_time, msg, connection.msgtype))
    return out


@pytest.fixture(scope="module")
def vlp16_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Simulator]:
    config = short_config()
    sim = Simulator(config)
    out = tmp_path_factory.mktemp("sim") / "rec"
    summary = simulate_recording(config, out, progress=False, workers=2, simulator=sim)
    assert summary.bag_dir == out and summary.calibration.is_file() and summary.sim_config.is_file()
    return out, sim


def test_bag_reads_back_with_topic_counts_and_qos(vlp16_recording: tuple[Path, Simulator]) -> None:
    path, sim = vlp16_recording
    with Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
    assert counts == {"/lidar/points": 10, "/camera/image_raw": 10, "/camera/camera_info": 10,
                      "/sim/label_image": 10, "/odom": 50, "/sim/true_pose": 50}
    assert types["/lidar/points"] == "sensor_msgs/msg/PointCloud2"
    assert types["/sim/true_pose"] == "geometry_msgs/msg/PoseStamped"
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"] for t in meta["topics_with_message_count"]}
    reliability = {name: (value[0]["reliability"] if isinstance(value, list) else yaml.safe_load(value)[0]["reliability"])
                   for name, value in qos.items()}
    best_effort = {r for n, r in reliability.items() if n in ("/lidar/points", "/camera/image_raw", "/sim/label_image")}
    reliable = {r for n, r in reliability.items() if n in ("/odom", "/sim/true_pose")}
    assert len(best_effort) == 1 and len(reliable) == 1 and best_effort != reliable


def test_messages_carry_ground_truth_and_match_the_simulator(vlp16_recording: tuple[Path, Simulator]) -> None:
    path, sim = vlp16_recording
    messages = read_all(path)
    bag_time, cloud_msg, _ = messages["/lidar/points"][3]
    assert cloud_msg.header.frame_id == "velodyne" and cloud_msg.point_step == 25
    assert (cloud_msg.height, cloud_msg.width) == (1800, 16) and not cloud_msg.is_dense
    assert [(f.name, f.offset, f.datatype) for f in cloud_msg.fields] == [
        ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4), ("time", 18, 7),
        ("gt_label", 22, 2), ("gt_instance", 23, 4)]
    cloud = cloud_to_array(cloud_msg, keep_organized=True)
    expected = sim.lidar_frame(3)
    assert stamp_to_ns(cloud_msg.header.stamp) == expected.stamp_ns and bag_time > expected.stamp_ns
    np.testing.assert_array_equal(cloud["gt_label"], expected.cloud["gt_label"])
    np.testing.assert_array_equal(cloud["x"], expected.cloud["x"])
    assert set(np.unique(cloud["gt_label"])) >= {0, NO_LABEL}

    images = messages["/camera/image_raw"]
    infos = messages["/camera/camera_info"]
    masks = messages["/sim/label_image"]
    frame = sim.camera_frame(4)
    image, info, mask = images[4][1], infos[4][1], masks[4][1]
    assert image.encoding == "bayer_rggb8" and mask.encoding == "mono8" and image.header.frame_id == "camera"
    assert stamp_to_ns(image.header.stamp) == stamp_to_ns(mask.header.stamp) == stamp_to_ns(info.header.stamp) == frame.stamp_ns
    np.testing.assert_array_equal(image_to_array(mask), frame.image.label)
    raw = image_to_array(image)
    np.testing.assert_array_equal(raw[0::2, 0::2], frame.image.rgb[0::2, 0::2, 0])  # R sites of RGGB
    assert image_to_rgb(image).shape == (120, 160, 3)
    assert camera_info_to_model(info) == sim.camera
    # Camera stamps are not aligned with the lidar's.
    lidar_stamps = np.array([stamp_to_ns(m.header.stamp) for _, m, _ in messages["/lidar/points"]])
    camera_stamps = np.array([stamp_to_ns(m.header.stamp) for _, m, _ in images])
    assert np.min(np.abs(camera_stamps[:, None] - lidar_stamps[None, :])) > 2_000_000

    odom = messages["/odom"][20][1]
    truth = messages["/sim/true_pose"][20][1]
    assert odom.header.frame_id == truth.header.frame_id == "odom" and odom.child_frame_id == "base_link"
    assert odom.pose.pose.position.z == 0.0
    np.testing.assert_allclose(pose_to_matrix(truth.pose), sim.true_poses([sim.odom_times[20]])[0], atol=1e-9)
    bag_times = [t for topic in messages.values() for t, _, _ in topic]
    assert len(bag_times) == 140


def test_recording_is_deterministic_across_workers_and_storage(tmp_path: Path,
                                                               vlp16_recording: tuple[Path, Simulator]) -> None:
    path, sim = vlp16_recording
    other = tmp_path / "again"
    simulate_recording(sim.config, other, storage="mcap", progress=False, workers=1)
    first, second = read_all(path), read_all(other)
    assert first.keys() == second.keys()
    for topic in first:
        assert len(first[topic]) == len(second[topic]), topic
        for (t1, m1, _), (t2, m2, _) in zip(first[topic], second[topic]):
            assert t1 == t2 and m1 == m2, topic
    with pytest.raises(BagError):
        simulate_recording(sim.config, other, progress=False, workers=1)


def test_cli_writes_linescan_recording_with_calibration(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "scan"
    code = simulate_tool.main(["--preset", "sugarbeet", "--sensor", "linescan", "--seconds", "0.5", "--seed", "3",
                               "--day", "7", "--out", str(out), "--rgb", "--imu", "--width", "96", "--height", "72",
                               "--no-progress", "--workers", "1"])
    assert code == 0 and "wrote" in capsys.readouterr().out
    calibration = yaml.safe_load((out / "calibration.yaml").read_text())
    params = calibration["/**"]["ros__parameters"]
    assert calibration["/**/pose_corrector"]["ros__parameters"]["sensor"] == "linescan"
    assert calibration["/**/pose_corrector"]["ros__parameters"]["imu_mode"] == "replace"  # the drive has an IMU
    assert calibration["/**/scan_integrator"]["ros__parameters"]["max_scans"] >= 25  # >= 1 s of the 25 Hz scanner
    assert all(isinstance(v, float) for v in params["lidar_to_base"] + params["camera_to_base"])
    assert len(params["lidar_to_base"]) == 6 and len(params["camera_to_base"]) == 6
    config = config_from_dict(json.loads((out / "sim_config.json").read_text()))
    assert config.sensor == "linescan" and config.field.seed == 3 and config.field.day == 7
    assert tuple(params["lidar_to_base"]) == config.linescan.mount
    messages = read_all(out)
    assert {t: len(v) for t, v in messages.items()} == {
        "/scan": 12, "/sim/scan_points": 12, "/camera/image_raw": 5, "/camera/camera_info": 5,
        "/sim/label_image": 5, "/odom": 25, "/sim/true_pose": 25, "/imu": 50}
    scan = messages["/scan"][4][1]
    points = cloud_to_array(messages["/sim/scan_points"][4][1])
    assert scan.header.frame_id == "laser" and len(scan.ranges) == len(points) == 361
    finite = np.isfinite(np.asarray(scan.ranges))
    np.testing.assert_allclose(np.hypot(points["x"], points["y"])[finite], np.asarray(scan.ranges)[finite], rtol=1e-5)
    assert messages["/camera/image_raw"][0][1].encoding == "rgb8"
    # An existing output directory is refused with a typed error -> exit code 2.
    assert simulate_tool.main(["--out", str(out), "--seconds", "0.5", "--no-progress"]) == 2


@pytest.mark.parametrize("compression", ["jpeg", "png"])
def test_cli_writes_compressed_images_and_configures_the_colouriser_for_them(tmp_path: Path, compression: str) -> None:
    """--compressed: image_transport's CompressedImage on /camera/image_raw/compressed (no raw topic), the
    calibration sets the colouriser's image_transport, and the pixels are the rendered colour image."""
    from weedseg_ros.msgs.image import compressed_to_rgb

    out = tmp_path / compression
    assert simulate_tool.main(["--seconds", "0.4", "--seed", "2", "--out", str(out), "--compressed", compression,
                               "--width", "96", "--height", "72", "--no-progress", "--workers", "1"]) == 0
    calibration = yaml.safe_load((out / "calibration.yaml").read_text())
    assert calibration["/**/colouriser"]["ros__parameters"] == {"image_transport": "compressed"}
    assert "imu_mode" not in calibration["/**/pose_corrector"]["ros__parameters"]  # no IMU: the ground fit's roll/pitch
    assert json.loads((out / "sim_config.json").read_text())["camera"]["bayer"] is False  # what was written
    raw_out = tmp_path / "raw"
    assert simulate_tool.main(["--seconds", "0.4", "--seed", "2", "--out", str(raw_out), "--rgb",
                               "--width", "96", "--height", "72", "--no-progress", "--workers", "1"]) == 0
    assert "/**/colouriser" not in yaml.safe_load((raw_out / "calibration.yaml").read_text())
    with Reader(out) as reader, Reader(raw_out) as raw_reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/camera/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
        assert "/camera/image_raw" not in types
        compressed = [deserialize_message(bytes(d), message_class("sensor_msgs/msg/CompressedImage"))
                      for c, _, d in reader.messages() if c.topic == "/camera/image_raw/compressed"]
        raw = [deserialize_message(bytes(d), message_class("sensor_msgs/msg/Image"))
               for c, _, d in raw_reader.messages() if c.topic == "/camera/image_raw"]
    assert len(compressed) == len(raw) >= 3
    for msg, reference in zip(compressed, raw):
        assert msg.format == f"rgb8; {compression} compressed bgr8" and msg.header.stamp == reference.header.stamp
        error = np.abs(compressed_to_rgb(msg).astype(int) - image_to_rgb(reference))
        assert error.max() == 0 if compression == "png" else np.median(error) <= 6, np.percentile(error, [50, 90, 99])  # q95 on textured 96 px
