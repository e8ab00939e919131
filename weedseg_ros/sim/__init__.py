"""Simulated field with ground truth: terrain, crop, weeds, robot motion, lidar and camera models.

Python API::

    from weedseg_ros.sim import Simulator, sim_config, simulate_recording

    config = sim_config("boxwood", "vlp16", seconds=20, seed=1, day=1)
    sim = Simulator(config)               # field + drive + sensors, nothing computed yet
    scan = sim.lidar_frame(0)             # .cloud: VLP-16 layout + gt_label/gt_instance, .stamp_ns
    frame = sim.camera_frame(0)           # .image.rgb, .image.label (class mask), .T_odom_camera
    stamps, odom = sim.odometry()         # drifting x, y, yaw at 50 Hz
    T = sim.true_poses(sim.odom_times)    # true T_odom_base_link (with roll, pitch, z)
    summary = simulate_recording(config, "/tmp/rec")   # rosbag2 + calibration.yaml + sim_config.json

Frames and the meaning of the true pose (see :mod:`weedseg_ros.sim.motion`): ``odom`` is the field frame
(x along the rows, z = 0 the level mean soil plane) and the odometry starts at the true pose; ``base_link``
is the centre of the four wheel contacts with its x-y plane the least-squares plane through them.  So the
roll, pitch and z of ``/sim/true_pose`` are base_link's tilt and height w.r.t. the field's ground plane,
which is what a ground-plane pose corrector estimates; x, y, yaw differ from ``/odom`` by the odometry drift.

Modules: ``config`` (dataclasses, presets), ``field`` (heightmap + materials), ``raycast``, ``motion``,
``lidar``, ``illumination``, ``render``, ``simulator`` (in-memory frames), ``recording`` (rosbag2; needs
rclpy), ``pictures`` (documentation figures; needs matplotlib).
"""

from __future__ import annotations

from typing import Any

from weedseg_ros.sim.config import (
    CameraConfig, FieldConfig, LineScanConfig, RobotConfig, SimConfig, Vlp16Config, field_preset, sim_config,
)
from weedseg_ros.sim.field import Field, generate_field
from weedseg_ros.sim.simulator import Simulator

__all__ = [
    "CameraConfig", "FieldConfig", "LineScanConfig", "RobotConfig", "SimConfig", "Vlp16Config",
    "field_preset", "sim_config", "Field", "generate_field", "Simulator", "simulate_recording",
]


def __getattr__(name: str) -> Any:
    """``simulate_recording`` is imported on first use (it pulls in rclpy and rosbags)."""
    if name == "simulate_recording":
        from weedseg_ros.sim.recording import simulate_recording  # noqa: PLC0415

        return simulate_recording
    raise AttributeError(f"module 'weedseg_ros.sim' has no attribute {name!r}")
