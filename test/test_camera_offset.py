"""The camera's time offset: the colouriser takes the camera pose at the exposure (stamp + camera_time_offset),
the simulator can stamp frames late, and ``weedseg_ros camera-offset`` finds the offset from a recording."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import PointCloud2

from test_node_colouriser import CAMERA, ROBOT_X, cloud, colouriser, ground, image
from test_node_harness import Harness
from weedseg_ros.core.stages.colourisation import ColourisationWaitConfig
from weedseg_ros.core.transforms import planar_transform
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.camera_info import model_to_camera_info
from weedseg_ros.msgs.geometry import matrix_to_pose
from weedseg_ros.msgs.pointcloud2 import cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.sim.config import sim_config
from weedseg_ros.sim.recording import simulate_recording
from weedseg_ros.sim.simulator import Simulator
from weedseg_ros.tools import camera_offset
from weedseg_ros.tools.camera_offset import angle_grid, doubts, offset_grid, scan_offsets, scan_rotations

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
SPEED = 1.0  # m/s along base_link x
LATENCY = 0.05  # s: the simulated camera's stamps are this late


def moving_odometry(stamp_ns: int) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.pose.pose = matrix_to_pose(planar_transform(ROBOT_X + SPEED * (stamp_ns - T0) / 1e9, 0.0, 0.0))
    return msg


def pixels_of_one_set(context, offset: float, image_stamp_ns: int, cloud_stamp_ns: int) -> np.ndarray:
    """(u, v) of the test cloud coloured by a colouriser with ``camera_time_offset`` ``offset`` from an image
    stamped ``image_stamp_ns``, the robot driving at SPEED."""
    node = colouriser(context, Parameter("camera_time_offset", value=offset))
    harness = Harness(context, node)
    try:
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        harness.deliver(node, "/weedseg/ground", ground(T0))
        for i in range(21):
            harness.deliver(node, "/odom", moving_odometry(T0 + i * 50 * MS))
        for later in (0, 100 * MS, 200 * MS):  # the next sets complete the first
            harness.deliver(node, "/camera/image_raw", image(image_stamp_ns + later))
            harness.deliver(node, "/camera/camera_info",
                            model_to_camera_info(CAMERA, "camera_optical", image_stamp_ns + later))
            harness.deliver(node, "/weedseg/integrated", cloud(cloud_stamp_ns + later))
        assert harness.spin_until(lambda: len(coloured) >= 1), node.diagnostics.drops_total
        points = cloud_to_array(coloured[0])
        return np.column_stack([points["u"], points["v"]])
    finally:
        harness.close()


def test_the_colouriser_takes_the_camera_pose_at_the_exposure(context):
    # An image exposed at T0 + 50 ms: stamped then (offset 0), or 100 ms late with offset -0.1 s: the same pixels.
    on_time = pixels_of_one_set(context, 0.0, T0 + 50 * MS, T0 + 60 * MS)
    late_corrected = pixels_of_one_set(context, -0.1, T0 + 150 * MS, T0 + 60 * MS)
    np.testing.assert_allclose(late_corrected, on_time, atol=1e-3)
    # Uncorrected, the late image is coloured from where the robot was 100 ms later: 10 cm further along x,
    # so the points lie 10 cm further behind it, which the downward camera (optical y = -x_base, fy 50 px, the
    # ground 1 m below) sees 5 px further down.
    late = pixels_of_one_set(context, 0.0, T0 + 150 * MS, T0 + 60 * MS)
    np.testing.assert_allclose(late[:, 0], on_time[:, 0], atol=1e-3)
    np.testing.assert_allclose(late[:, 1] - on_time[:, 1], 50.0 * SPEED * 0.1 / 1.0, atol=1e-3)


def test_camera_time_offset_is_range_checked():
    with pytest.raises(ConfigError):
        ColourisationWaitConfig(camera_time_offset=0.6)
    assert ColourisationWaitConfig(camera_time_offset=-0.04).camera_time_offset == -0.04


def test_the_simulator_stamps_camera_frames_late_by_their_latency():
    config = sim_config("boxwood", "vlp16", seconds=1.0, seed=3, day=1)
    late = dataclasses.replace(config, camera=dataclasses.replace(config.camera, stamp_latency=LATENCY))
    on_time_sim, late_sim = Simulator(config), Simulator(late)
    np.testing.assert_array_equal(late_sim.camera_times, on_time_sim.camera_times)  # the same exposures
    k = 3
    assert late_sim.camera_stamp_ns(late_sim.camera_times[k]) - on_time_sim.camera_stamp_ns(on_time_sim.camera_times[k]) \
        == round(LATENCY * 1e9)
    np.testing.assert_allclose(late_sim.camera_pose(late_sim.camera_times[k]),
                               on_time_sim.camera_pose(on_time_sim.camera_times[k]))


@pytest.fixture(scope="module")
def late_drive(tmp_path_factory):
    """A 4 s boxwood drive whose camera stamps frames LATENCY late."""
    config = sim_config("boxwood", "vlp16", seconds=4.0, seed=5, day=1)
    config = dataclasses.replace(config, camera=dataclasses.replace(config.camera, stamp_latency=LATENCY))
    bag = tmp_path_factory.mktemp("late_camera") / "drive"
    simulate_recording(config, bag, progress=False)
    return bag


def test_camera_offset_finds_the_latency_of_a_late_camera(late_drive):
    scan = scan_offsets(late_drive, offset_grid(0.1, 0.02))
    assert scan.configured == 0.0
    assert scan.frames >= 25
    assert scan.best == pytest.approx(-LATENCY, abs=0.015), (scan.offsets, scan.agreement)
    best = int(np.nanargmax(scan.agreement))
    assert scan.agreement[best] > scan.agreement[scan.offsets.size // 2]  # better than the configured 0


def test_camera_offset_measures_from_the_configured_offset(late_drive, tmp_path, capsys):
    from weedseg_ros.tools.cli import CALIBRATION_FILE
    from weedseg_ros.tools.demo import REPO_CONFIG

    robot = tmp_path / "robot.yaml"
    robot.write_text(f"/**/colouriser:\n  ros__parameters:\n    camera_time_offset: {-LATENCY}\n")
    files = [str(REPO_CONFIG), str(late_drive / CALIBRATION_FILE), str(robot)]
    assert camera_offset.main([str(late_drive), "--params", *files, "--span", "0.06", "--step", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "camera_time_offset -0.050 s" in out and "(configured)" in out
    best = float(out.split("best: camera_time_offset:")[1].split()[0])
    assert best == pytest.approx(-LATENCY, abs=0.015), out  # the corrected colouring is already the best


def test_camera_offset_turns_a_mis_yawed_camera_back(late_drive, tmp_path):
    from weedseg_ros.tools.cli import CALIBRATION_FILE
    from weedseg_ros.tools.demo import REPO_CONFIG

    calibration = yaml.safe_load((late_drive / CALIBRATION_FILE).read_text())
    true = [float(v) for v in calibration["/**"]["ros__parameters"]["camera_to_base"]]
    given = [*true[:5], float(true[5] + np.radians(1.5))]  # the camera's yaw 1.5 degrees off
    robot = tmp_path / "robot.yaml"
    robot.write_text("/**:\n  ros__parameters:\n    camera_to_base: [" + ", ".join(repr(float(v)) for v in given) + "]\n")
    files = [str(REPO_CONFIG), str(late_drive / CALIBRATION_FILE), str(robot)]
    turns = scan_rotations(late_drive, angle_grid(2.0, 0.5), camera_time_offset=-LATENCY, sweeps=2, param_files=files,
                           max_frames=24)
    assert turns.after > turns.before
    found = turns.camera_to_base
    assert found[:3] == pytest.approx(true[:3])  # a turn moves no mount
    assert abs(found[5] - true[5]) < 0.5 * abs(given[5] - true[5]), (found, true)


def test_a_flat_or_edge_agreement_is_doubted():
    offsets = offset_grid(0.04, 0.02)
    flat = camera_offset.OffsetScan(offsets, np.full(5, 0.5), 0.0, 0.0, 10, 1000)
    assert any("hardly moved" in reason for reason in doubts(flat))
    edge = camera_offset.OffsetScan(offsets, np.array([0.5, 0.49, 0.48, 0.47, 0.46]), 0.0, -0.04, 10, 1000)
    assert [reason for reason in doubts(edge) if "larger --span" in reason]
    peaked = camera_offset.OffsetScan(offsets, np.array([0.46, 0.5, 0.49, 0.47, 0.46]), 0.0, -0.02, 10, 1000)
    assert doubts(peaked) == []
    rows = np.vstack([np.array([0.46, 0.5, 0.49, 0.47, 0.46]), np.full(5, 0.5), np.array([0.5, 0.49, 0.48, 0.47, 0.46])])
    turns = camera_offset.RotationScan(offsets * 50, rows, (0.0, 0.0, -2.0), (0.0,) * 6, 10, 0.5, 0.5)
    reasons = doubts(turns)
    assert len(reasons) == 3 and reasons[0].startswith("turn about optical y") and "--angle-span" in reasons[2]


def test_bad_offset_grids_are_refused():
    for span, step in ((0.1, 0.0), (-0.1, 0.01), (0.6, 0.01), (0.5, 0.001)):
        with pytest.raises(ConfigError):
            offset_grid(span, step)
    with pytest.raises(ConfigError):
        angle_grid(12.0, 0.5)
    np.testing.assert_allclose(offset_grid(0.05, 0.02), [-0.04, -0.02, 0.0, 0.02, 0.04])
