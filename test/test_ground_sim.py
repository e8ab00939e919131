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
        T = sim.true_poses([sim.lidar_time(index)])[0]
        roll, pitch, _ = rpy_from_rotation(T[:3, :3])
        levelled, est = corrector.process(frame.cloud, frame.stamp_ns)
        assert est.accepted
        errors.append((est.roll - roll, est.pitch - pitch, est.z - T[2, 3]))
        nominal.append((roll, pitch, T[2, 3]))
        assert set(frame.cloud.dtype.names) == set(levelled.dtype.names)
    rms = np.sqrt(np.mean(np.square(errors), axis=0))
    rms_nominal = np.sqrt(np.mean(np.square(nominal), axis=0))
    assert rms[0] < np.radians(0.4) and rms[1] < np.radians(0.4) and rms[2] < 0.012
    assert np.all(rms < rms_nominal)
