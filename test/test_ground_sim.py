"""Pose correction on the simulator's rough boxwood field against the true chassis pose (if weedseg_ros.sim exists)."""

from __future__ import annotations

import numpy as np
import pytest

from weedseg_ros.core.ground import GroundConfig, PoseCorrector
from weedseg_ros.core.transforms import rpy_from_rotation

sim_config_module = pytest.importorskip("weedseg_ros.sim.config")
simulator_module = pytest.importorskip("weedseg_ros.sim.simulator")


def test_vlp16_correction_beats_the_nominal_pose_on_the_simulated_field() -> None:
    sim = simulator_module.Simulator(sim_config_module.sim_config("boxwood", "vlp16", seconds=2.0, seed=3))
    corrector = PoseCorrector(GroundConfig(lidar_to_base=tuple(sim.config.vlp16.mount), nominal_height=0.0))
    errors, nominal = [], []
    for index in range(0, sim.lidar_count, 2):
        frame = sim.lidar_frame(index)
        roll, pitch, z = sim.true_roll_pitch_z([sim.lidar_time(index)])[0]
        levelled, est = corrector.process(frame.cloud, frame.stamp_ns)
        assert est.accepted
        errors.append((est.roll - roll, est.pitch - pitch, est.z - z))
        nominal.append((roll, pitch, z))
        assert set(frame.cloud.dtype.names) == set(levelled.dtype.names)
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    rms_nominal = np.sqrt(np.mean(np.square(nominal), axis=0))
    # Measured 0.12 deg / 0.16 deg / 0.60 cm here; the nominal pose is 0.37 deg / 0.39 deg / 1.16 cm.
    assert rms[0] < np.radians(0.2) and rms[1] < np.radians(0.25) and rms[2] < 0.008
    assert np.all(rms < 0.7 * rms_nominal)


def test_line_scan_on_the_simulated_field_pitch_and_imu() -> None:
    """Line scan over 15 s: pitch and z improve on the nominal pose once the height average settled.  Roll is
    not asserted: the ground line 1.3 m ahead, across a ridged row partly hidden by the crop, does not predict
    the chassis roll set by the wheels (about 1 deg RMS on this field); with an IMU it is fine."""
    import dataclasses

    from weedseg_ros.core.config import replace
    from weedseg_ros.core.transforms import quaternion_to_rotation

    config = sim_config_module.sim_config("boxwood", "linescan", seconds=15.0, seed=3)
    config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=True))
    sim = simulator_module.Simulator(config)
    base = GroundConfig(sensor="linescan", lidar_to_base=tuple(config.linescan.mount), nominal_height=0.0,
                        min_inliers=30)
    imu_stamps, imu = sim.imu()
    imu_roll, imu_pitch, _ = rpy_from_rotation(quaternion_to_rotation(*imu.quaternion.T))
    frames = list(sim.lidar_frames())
    truth = sim.true_roll_pitch_z([sim.lidar_time(frame.index) for frame in frames])
    results = {}
    for mode in ("none", "replace"):
        corrector = PoseCorrector(replace(base, imu_mode=mode))
        errors, k = [], 0
        for frame, true in zip(frames, truth):
            while mode != "none" and k < len(imu_stamps) and imu_stamps[k] <= frame.stamp_ns:
                corrector.update_imu(int(imu_stamps[k]), float(imu_roll[k]), float(imu_pitch[k]))
                k += 1
            _, est = corrector.process(frame.scan.points, frame.stamp_ns)
            errors.append(np.array([est.roll, est.pitch, est.z]) - true)
        results[mode] = np.sqrt(np.mean(np.square(errors[len(frames) // 4:]), axis=0))
    nominal = np.sqrt(np.mean(np.square(truth[len(frames) // 4:]), axis=0))
    # Measured pitch 0.49 deg against 1.44 deg nominal.
    assert results["none"][1] < 0.45 * nominal[1] and results["none"][2] < nominal[2]
    assert results["replace"][0] < np.radians(0.3) and results["replace"][1] < np.radians(0.3)
    assert results["replace"][2] < nominal[2]
