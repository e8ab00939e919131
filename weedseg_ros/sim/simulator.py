"""In-memory simulation: lidar scans, camera frames, odometry, IMU and true poses as numpy data (no ROS).

``Simulator(config)`` builds the field, the drive and the sensor models once; then every sample is computed
on demand, deterministically from ``(config.field.seed, config.field.day)`` and the sample index, so tests and
tools can take any frame without producing a whole recording.

Stamps: the drive starts at ``start_ns = start_time + day * 86400 s``; lidar scans are stamped at the start of
their sweep (points carry ``time`` relative to it); camera frames are exposed at ``k / rate + stamp_offset +
jitter`` (not aligned with the lidar) and stamped ``stamp_latency`` later; odometry and the true pose at
``k / odom_rate``.
"""

from __future__ import annotations

import dataclasses
from typing import Iterator

import numpy as np

from weedseg_ros.core.transforms import extrinsic_from_xyzrpy, rpy_from_rotation
from weedseg_ros.errors import ConfigError
from weedseg_ros.sim.config import SimConfig
from weedseg_ros.sim.field import Field, generate_field
from weedseg_ros.sim.illumination import Illumination, daylight
from weedseg_ros.sim.lidar import LineScan, LineScanModel, Vlp16Model
from weedseg_ros.sim.motion import ImuSamples, OdometrySamples, Trajectory
from weedseg_ros.sim.raycast import HeightmapRaycaster
from weedseg_ros.sim.render import CameraRenderer, RenderedFrame, camera_model

__all__ = ["Simulator", "LidarFrame", "LineScanFrame", "CameraFrame", "NS"]

NS = 1_000_000_000
LIDAR_FRAME = "velodyne"
LASER_FRAME = "laser"
CAMERA_FRAME = "camera"


@dataclasses.dataclass
class LidarFrame:
    index: int
    stamp_ns: int
    cloud: np.ndarray  # VLP16_DTYPE, organized (firings, 16) or flat
    T_odom_lidar: np.ndarray  # true sensor pose at the scan start


@dataclasses.dataclass
class LineScanFrame:
    index: int
    stamp_ns: int
    scan: LineScan
    T_odom_laser: np.ndarray


@dataclasses.dataclass
class CameraFrame:
    index: int
    stamp_ns: int
    image: RenderedFrame
    T_odom_camera: np.ndarray  # true optical-frame pose at the exposure


class Simulator:
    """The field, the drive and the sensors of one :class:`SimConfig`."""

    def __init__(self, config: SimConfig, *, field: Field | None = None) -> None:
        if not isinstance(config, SimConfig):
            raise ConfigError(f"Simulator needs a SimConfig, got {type(config).__name__}")
        if field is not None and field.config != config.field:
            raise ConfigError("the given field was generated from a different FieldConfig than config.field")
        self.config = config
        seed = config.field.seed
        self.field = field if field is not None else generate_field(config.field)
        self.field_from_config = field is None  # a worker process can rebuild this simulator from its config
        self.caster = HeightmapRaycaster(self.field.height, self.field.x0, self.field.y0, self.field.cell)
        self.trajectory = Trajectory(self.field, config.robot, seed)
        self.light: Illumination = daylight(config.field.day)
        self.camera = camera_model(config.camera)
        self.T_base_camera = extrinsic_from_xyzrpy(config.camera.mount)
        self._renderer: CameraRenderer | None = None
        self.start_ns = int(round(config.start_time * NS)) + config.field.day * 86400 * NS
        if config.sensor == "vlp16":
            self.lidar = Vlp16Model(self.field, self.trajectory, config.vlp16, self.caster, seed)
            self.lidar_rate = config.vlp16.rate
            self.T_base_lidar = self.lidar.T_base_lidar
            self.lidar_frame_id = LIDAR_FRAME
        else:
            self.lidar = LineScanModel(self.field, self.trajectory, config.linescan, self.caster, seed)
            self.lidar_rate = config.linescan.rate
            self.T_base_lidar = self.lidar.T_base_laser
            self.lidar_frame_id = LASER_FRAME
        self.lidar_count = int(np.floor(config.seconds * self.lidar_rate + 1e-9))
        self.camera_count = int(np.floor(config.seconds * config.camera.rate + 1e-9))
        jitter_rng = np.random.default_rng([seed, config.field.day, 0xCA7])
        base = np.arange(self.camera_count) / config.camera.rate + config.camera.stamp_offset
        jitter = jitter_rng.normal(0.0, config.camera.stamp_jitter, self.camera_count)
        self.camera_times = np.maximum(base + np.clip(jitter, -0.4 / config.camera.rate, 0.4 / config.camera.rate), 0.0)
        self.odom_times = np.arange(int(np.floor(config.seconds * config.robot.odom_rate + 1e-9))) / config.robot.odom_rate
        self.imu_times = np.arange(int(np.floor(config.seconds * config.robot.imu_rate + 1e-9))) / config.robot.imu_rate

    # -------------------------------------------------------------------------------- time helpers
    def stamp_ns(self, t_s: np.ndarray | float) -> np.ndarray | int:
        """Absolute stamp(s) [ns] of simulation time(s) [s]."""
        if np.ndim(t_s) == 0:
            return self.start_ns + int(round(float(t_s) * NS))
        return self.start_ns + np.round(np.asarray(t_s) * NS).astype(np.int64)

    def lidar_time(self, index: int) -> float:
        return index / self.lidar_rate

    # -------------------------------------------------------------------------------- samples
    def true_poses(self, t_s: np.ndarray) -> np.ndarray:
        """True ``T_odom_base_link`` (N, 4, 4) at simulation times [s]."""
        return self.trajectory.poses(np.asarray(t_s, dtype=np.float64))

    def true_roll_pitch_z(self, t_s: np.ndarray) -> np.ndarray:
        """(N, 3) true roll, pitch [rad] and height [m] of base_link over the field's ground plane at times [s]:
        what a pose correction should recover."""
        poses = self.true_poses(t_s)
        roll, pitch, _ = rpy_from_rotation(poses[:, :3, :3])
        return np.column_stack([roll, pitch, poses[:, 2, 3]])

    def odometry(self) -> tuple[np.ndarray, OdometrySamples]:
        """(stamps_ns, samples) of the wheel odometry over the whole drive."""
        return self.stamp_ns(self.odom_times), self.trajectory.odometry(self.odom_times)

    def imu(self) -> tuple[np.ndarray, ImuSamples]:
        return self.stamp_ns(self.imu_times), self.trajectory.imu(self.imu_times)

    def lidar_frame(self, index: int) -> LidarFrame | LineScanFrame:
        """Scan ``index`` (0-based) of the configured lidar."""
        t = self.lidar_time(index)
        T = self.true_poses([t])[0] @ self.T_base_lidar
        if self.config.sensor == "vlp16":
            return LidarFrame(index, self.stamp_ns(t), self.lidar.scan(index, t), T)
        return LineScanFrame(index, self.stamp_ns(t), self.lidar.scan(index, t), T)

    @property
    def renderer(self) -> CameraRenderer:
        if self._renderer is None:
            self._renderer = CameraRenderer(self.field, self.caster, self.camera, self.light, self.config.camera)
        return self._renderer

    def camera_stamp_ns(self, t_s: np.ndarray | float) -> np.ndarray | int:
        """The stamp of camera frames exposed at ``t_s`` [s]: ``stamp_latency`` later."""
        return self.stamp_ns(np.asarray(t_s, np.float64) + self.config.camera.stamp_latency)

    def camera_pose(self, t_s: float) -> np.ndarray:
        return self.true_poses([t_s])[0] @ self.T_base_camera

    def camera_frame(self, index: int) -> CameraFrame:
        """Camera frame ``index`` (0-based): rendered image, label mask, true camera pose."""
        t = float(self.camera_times[index])
        T = self.camera_pose(t)
        rng = np.random.default_rng([self.config.field.seed, self.config.field.day, index, 0xF4A])
        return CameraFrame(index, int(self.camera_stamp_ns(t)), self.renderer.render(T, t, rng), T)

    def lidar_frames(self) -> Iterator[LidarFrame | LineScanFrame]:
        for k in range(self.lidar_count):
            yield self.lidar_frame(k)

    def camera_frames(self) -> Iterator[CameraFrame]:
        for k in range(self.camera_count):
            yield self.camera_frame(k)
