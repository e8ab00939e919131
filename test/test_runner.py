"""The offline runner over a recording with a damaged message: counted as a drop, the run goes on."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from weedseg_ros.bag.reader import BagReader
from weedseg_ros.bag.writer import BagWriter
from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files, run_recording


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording

    bag = tmp_path_factory.mktemp("runner") / "drive"
    simulate_recording(sim_config("boxwood", "vlp16", seconds=1.5, seed=3, day=1), bag, progress=False)
    return bag


def _copy_with_one_truncated(source: Path, target: Path, topic: str, index: int) -> None:
    """``source`` rewritten to ``target`` with the ``index``-th message of ``topic`` cut to 40 bytes."""
    with BagReader(source) as reader, BagWriter(target) as writer:
        for name, msgtype in reader.topics.items():
            writer.add_topic(name, msgtype, list(reader.offered_qos[name]) or "reliable")
        seen = 0
        for message in reader.messages():
            raw = message.raw
            if message.topic == topic:
                if seen == index:
                    raw = raw[:40]
                seen += 1
            writer.write_raw(message.topic, message.stamp_ns, raw)
    for extra in source.iterdir():  # calibration.yaml and the simulator's config travel with the recording
        if extra.suffix in (".yaml", ".json") and extra.name != "metadata.yaml":
            shutil.copy(extra, target / extra.name)


def _frames(bag: Path) -> tuple[list[int], dict[str, int]]:
    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(bag)), extract_features=False)
    stamps = [result.stamp_ns for result in run_recording(bag, graph=graph)]
    return stamps, graph.drops


def test_a_damaged_message_is_a_drop_and_the_run_goes_on(drive: Path, tmp_path: Path) -> None:
    damaged = tmp_path / "damaged"
    _copy_with_one_truncated(drive, damaged, "/odom", 40)
    intact_frames, _ = _frames(drive)
    frames, drops = _frames(damaged)
    assert drops.get("undecodable_message") == 1
    assert len(intact_frames) >= 5 and frames == intact_frames  # one odometry sample less changes nothing here


def test_a_message_type_that_is_not_installed_is_named_not_counted_per_message(drive: Path, tmp_path: Path) -> None:
    from weedseg_ros.errors import BagError

    vendor = tmp_path / "vendor"
    shutil.copytree(drive, vendor)
    meta = vendor / "metadata.yaml"
    meta.write_text(meta.read_text().replace("nav_msgs/msg/Odometry", "agro_msgs/msg/Odometry"))
    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(vendor)), extract_features=False)
    with pytest.raises(BagError, match="agro_msgs/msg/Odometry.*not installed"):
        list(run_recording(vendor, graph=graph))


def test_a_recording_without_calibration_is_said_and_params_give_it(drive: Path, tmp_path: Path, capsys) -> None:
    """A ``ros2 bag record`` recording has no calibration.yaml: the tools say so, and ``--params`` (the robot's
    parameter file) gives the extrinsics to run-offline, train and evaluate alike."""
    from weedseg_ros.tools import evaluate, runner, train

    plain = tmp_path / "plain"
    shutil.copytree(drive, plain)
    (plain / "calibration.yaml").unlink()
    robot = tmp_path / "my_robot.yaml"
    robot.write_text((drive / "calibration.yaml").read_text())
    model = tmp_path / "model.npz"
    training = ["--bag", str(plain), "--model", "kmeans", "--features", "colour", "--labels", "gt", "--out", str(model),
                "--max-frames", "6"]
    assert train.main(training) != 0
    err = capsys.readouterr().err
    assert "has no calibration.yaml and no --params" in err and "camera_to_base" in err and "no coloured frame" in err
    params = ["--params", str(runner.DEFAULT_PARAMS), str(robot)]
    assert train.main([*training, *params]) == 0 and model.is_file()
    assert evaluate.main(["--bag", str(plain), *params, "--model", str(model), "--report", str(tmp_path / "report"),
                          "--max-frames", "6"]) == 0
    assert runner.main([str(plain), *params, "--max-frames", "3"]) == 0
    assert "no calibration.yaml" not in capsys.readouterr().err


def test_repeated_params_add_up_in_the_given_order() -> None:
    """``--params a.yaml --params b.yaml`` is ``--params a.yaml b.yaml`` (a repeated flag does not drop the first)."""
    import argparse

    from weedseg_ros.tools.cli import add_params_argument

    parser = argparse.ArgumentParser()
    add_params_argument(parser)
    assert parser.parse_args([]).params is None
    assert parser.parse_args(["--params", "a.yaml", "--params", "b.yaml", "c.yaml"]).params == ["a.yaml", "b.yaml", "c.yaml"]


def _copy_with_compressed_images(source: Path, target: Path, image_format: str) -> None:
    """``source`` rewritten to ``target`` with /camera/image_raw as image_transport's /camera/image_raw/compressed."""
    from rclpy.serialization import serialize_message

    from weedseg_ros.msgs.image import image_to_rgb, rgb_to_compressed_image
    from weedseg_ros.msgs.time import stamp_to_ns

    with BagReader(source) as reader, BagWriter(target) as writer:
        for name, msgtype in reader.topics.items():
            if name == "/camera/image_raw":
                writer.add_topic(name + "/compressed", "sensor_msgs/msg/CompressedImage", "sensor")
            else:
                writer.add_topic(name, msgtype, list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages():
            if message.topic != "/camera/image_raw":
                writer.write_raw(message.topic, message.stamp_ns, message.raw)
                continue
            image = reader.decode(message)
            compressed = rgb_to_compressed_image(image_to_rgb(image), image.header.frame_id,
                                                 stamp_to_ns(image.header.stamp), image_format=image_format)
            writer.write_raw(message.topic + "/compressed", message.stamp_ns, serialize_message(compressed))
    for extra in source.iterdir():
        if extra.suffix in (".yaml", ".json") and extra.name != "metadata.yaml":
            shutil.copy(extra, target / extra.name)


def test_a_recording_of_compressed_images_colours_as_the_raw_one(drive: Path, tmp_path: Path, capsys) -> None:
    """Robot bags often hold image_transport's compressed images only: with image_transport 'compressed' the
    graph takes /camera/image_raw/compressed; lossless PNG gives exactly the raw recording's coloured clouds."""
    import numpy as np

    compressed = tmp_path / "compressed"
    _copy_with_compressed_images(drive, compressed, "png")

    def coloured(bag: Path, transport: str) -> list:
        overrides = {"colouriser": {"image_transport": transport}}
        graph = OfflineGraph(GraphParameters.from_files(recording_param_files(bag), overrides), extract_features=False)
        return [result.coloured for result in run_recording(bag, graph=graph)]

    raw_frames = coloured(drive, "raw")
    png_frames = coloured(compressed, "compressed")
    assert len(raw_frames) >= 5 and len(png_frames) == len(raw_frames)
    for raw, png in zip(raw_frames, png_frames):
        assert (png.stamp_ns, png.image_stamp_ns) == (raw.stamp_ns, raw.image_stamp_ns)
        np.testing.assert_array_equal(png.rgb_image, raw.rgb_image)
        np.testing.assert_array_equal(png.cloud["rgb"].view(np.uint32), raw.cloud["rgb"].view(np.uint32))

    assert coloured(compressed, "raw") == []  # the raw topic is not there ...
    assert "set the colouriser's image_transport to compressed" in capsys.readouterr().err  # ... and it says so
    elsewhere = tmp_path / "front_camera"  # images on a topic of the driver's own: named, not silently ignored
    with BagReader(drive) as reader, BagWriter(elsewhere) as writer:
        for name, msgtype in reader.topics.items():
            writer.add_topic(name.replace("/camera/image_raw", "/front/image_color"), msgtype, list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages():
            writer.write_raw(message.topic.replace("/camera/image_raw", "/front/image_color"), message.stamp_ns, message.raw)
    assert list(run_recording(elsewhere, param_files=recording_param_files(drive), extract_features=False)) == []
    err = capsys.readouterr().err
    assert "has no /camera/image_raw, so nothing can be coloured" in err and "/front/image_color" in err

    from weedseg_ros.errors import BagError
    from weedseg_ros.tools.runner import recording_images

    raw_images = list(recording_images(drive, every=10))  # (the colour reference of training)
    assert len(raw_images) >= 2
    for found in (list(recording_images(compressed, every=10)), list(recording_images(compressed, every=10, transport="compressed"))):
        assert len(found) == len(raw_images) and all(np.array_equal(a, b) for a, b in zip(found, raw_images))
    with pytest.raises(BagError, match="no /camera/image_raw topic"):
        next(recording_images(compressed, transport="raw"))


def test_a_recording_of_a_namespaced_robot_runs_offline_with_its_namespace(drive: Path, tmp_path: Path, capsys) -> None:
    """`ros2 bag record -a` on a robot whose graph runs in /robot1 records /robot1/lidar/points, ...: the offline
    tools take --namespace, as the nodes took __ns (topics and the parameter sections that apply there)."""
    from weedseg_ros.errors import BagError
    from weedseg_ros.tools import runner

    robot = tmp_path / "robot1_drive"
    with BagReader(drive) as reader, BagWriter(robot) as writer:
        for name, msgtype in reader.topics.items():
            writer.add_topic("/robot1" + name, msgtype, list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages():
            writer.write_raw("/robot1" + message.topic, message.stamp_ns, message.raw)
    only_here = tmp_path / "robot1.yaml"  # a section for this namespace only: max_scans 5 instead of 10
    only_here.write_text("/robot1/scan_integrator:\n  ros__parameters:\n    max_scans: 5\n")
    files = [*recording_param_files(robot), drive / "calibration.yaml", only_here]

    def frames(bag: Path, namespace: str, param_files) -> list:
        return [(r.stamp_ns, r.coloured.cloud.size) for r in
                run_recording(bag, param_files=param_files, namespace=namespace, extract_features=False)]

    plain = frames(drive, "/", [*files[:-1], only_here])  # the root namespace: the /robot1 section does not apply
    assert frames(robot, "/robot1", files[:-1]) == plain
    fewer = frames(robot, "/robot1", files)
    assert [s for s, _ in fewer] == [s for s, _ in plain] and sum(n for _, n in fewer) < 0.8 * sum(n for _, n in plain)
    with pytest.raises(BagError, match="none of the graph's input topics .* give --namespace /robot1"):
        frames(robot, "/", files)
    assert runner.main([str(robot), "--namespace", "/robot1", "--params", *map(str, files[:-1]), "--max-frames", "3"]) == 0
    assert capsys.readouterr().out.count("frame ") >= 3
    from weedseg_ros.tools import train

    model = tmp_path / "model.npz"
    assert train.main(["--bag", str(robot), "--namespace", "robot1", "--params", *map(str, files[:-1]), "--model", "kmeans",
                       "--features", "colour", "--labels", "gt", "--out", str(model), "--max-frames", "6"]) == 0
    assert model.is_file()


def _renamed(source: Path, target: Path, names: dict[str, str]) -> Path:
    """``source`` with its topics renamed (``names``: old -> new), its calibration kept."""
    with BagReader(source) as reader, BagWriter(target) as writer:
        for name, msgtype in reader.topics.items():
            writer.add_topic(names.get(name, name), msgtype, list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages():
            writer.write_raw(names.get(message.topic, message.topic), message.stamp_ns, message.raw)
    shutil.copy(source / "calibration.yaml", target / "calibration.yaml")
    return target


def test_a_drivers_topic_names_are_said_with_the_remap_that_reads_them_and_remap_reads_them(drive: Path, tmp_path: Path,
                                                                                           capsys) -> None:
    """The velodyne driver publishes /velodyne_points: run-offline said "0 frames; drops none".  It names the
    missing input and the recorded topic of its type with the --remap to give, and run-offline, train and
    evaluate take --remap as replay does."""
    from weedseg_ros.errors import BagError
    from weedseg_ros.tools import evaluate, runner, train

    bag = _renamed(drive, tmp_path / "velodyne_driver", {"/lidar/points": "/velodyne_points", "/odom": "/wheel/odom"})
    with pytest.raises(BagError) as err:
        list(run_recording(bag, extract_features=False))
    text = str(err.value)
    assert "/velodyne_points (sensor_msgs/msg/PointCloud2): give --remap /velodyne_points:=/lidar/points" in text
    assert "/wheel/odom (nav_msgs/msg/Odometry): give --remap /wheel/odom:=/odom" in text
    assert "/camera/camera_info" not in text  # recorded under its graph name: not missing
    assert runner.main([str(bag), "--max-frames", "2"]) == 2
    assert "give --remap /velodyne_points:=/lidar/points" in capsys.readouterr().err

    remap = {"/velodyne_points": "/lidar/points", "/wheel/odom": "/odom"}
    remapped = [(r.stamp_ns, r.coloured.cloud.size) for r in run_recording(bag, remap=remap, extract_features=False)]
    original = [(r.stamp_ns, r.coloured.cloud.size) for r in run_recording(drive, extract_features=False)]
    assert len(original) >= 5 and remapped == original
    args = ["--remap", "/velodyne_points:=/lidar/points", "/wheel/odom:=/odom"]
    assert runner.main([str(bag), *args, "--max-frames", "3"]) == 0
    assert capsys.readouterr().out.count("frame ") >= 3
    model = tmp_path / "model.npz"
    assert train.main(["--bag", str(bag), *args, "--model", "kmeans", "--features", "colour", "--labels", "gt",
                       "--out", str(model), "--max-frames", "6"]) == 0
    assert evaluate.main(["--bag", str(bag), *args, "--model", str(model), "--report", str(tmp_path / "report"),
                          "--max-frames", "4"]) == 0
    with pytest.raises(BagError, match="not in"):
        list(run_recording(bag, remap={"/nothing": "/lidar/points"}, extract_features=False))


def test_the_recordings_focal_length_is_its_camera_infos(drive: Path, tmp_path: Path) -> None:
    import json

    from weedseg_ros.errors import BagError
    from weedseg_ros.sim.config import SimConfig, config_from_dict
    from weedseg_ros.sim.render import camera_model
    from weedseg_ros.tools.runner import recording_focal_length

    config = config_from_dict(json.loads((drive / "sim_config.json").read_text()))
    assert isinstance(config, SimConfig)
    assert recording_focal_length(drive) == pytest.approx(float(camera_model(config.camera).K_image[0, 0]))
    with pytest.raises(BagError, match="camera_info"):
        recording_focal_length(drive, namespace="/robot1")
