"""Configuration of the simulated field, robot and sensors (frozen, validated dataclasses).

Everything the simulator draws at random is derived from two integers: ``seed`` (which plants, weeds,
stones, potholes, odometry noise) and ``day`` (illumination).  Training and test recordings should use
different seeds *and* different days, as in paper 000.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from weedseg_ros.core.config import param, validate
from weedseg_ros.errors import ConfigError

__all__ = [
    "FieldConfig",
    "RobotConfig",
    "Vlp16Config",
    "LineScanConfig",
    "CameraConfig",
    "SimConfig",
    "PRESETS",
    "field_preset",
    "sim_config",
    "camera_mount",
    "config_to_dict",
    "config_from_dict",
]

PRESETS = ("boxwood", "sugarbeet")


def camera_mount(x: float, y: float, z: float, tilt_deg: float) -> tuple:
    """camera_to_base [x,y,z,roll,pitch,yaw] of an optical frame looking forward, ``tilt_deg`` below the horizon."""
    # Optical frame (z forward, x right, y down) of a level forward camera is rpy(-pi/2, 0, -pi/2); tilting
    # it down by t about base_link's y axis is the same as rolling the optical frame by -(t) about its x.
    return (float(x), float(y), float(z), -math.pi / 2 - math.radians(tilt_deg), 0.0, -math.pi / 2)


class _Validated:
    """Mixin: validate every field (and sensor mounts / distortion) right after construction."""

    def __post_init__(self) -> None:
        validate(self)
        name = type(self).__name__
        mount = getattr(self, "mount", None)
        if mount is not None:
            if len(mount) != 6 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in mount):
                raise ConfigError(f"{name}.mount must be 6 finite numbers [x,y,z,roll,pitch,yaw], got {mount!r}")
            object.__setattr__(self, "mount", tuple(float(v) for v in mount))
        dist = getattr(self, "distortion", None)
        if dist is not None:
            if len(dist) != 5:
                raise ConfigError(f"{name}.distortion must be 5 plumb_bob coefficients, got {dist!r}")
            object.__setattr__(self, "distortion", tuple(float(v) for v in dist))


@dataclasses.dataclass(frozen=True)
class FieldConfig(_Validated):
    """The field corridor: crop rows along +x, weeds, soil, stones, withered foliage, a pothole."""

    preset: str = param("boxwood", "crop kind (boxwood spheres or sugar-beet rosettes)", choices=PRESETS)
    seed: int = param(1, "random seed of the field's content (plants, weeds, soil)", min=0)
    day: int = param(1, "day index: selects the illumination", min=0)
    length: float = param(12.0, "corridor length along the rows [m]", min=1.0, max=60.0)
    width: float = param(4.0, "corridor width across the rows [m]", min=1.0, max=12.0)
    cell: float = param(0.005, "heightmap cell size [m]", min=0.002, max=0.05)
    x_start: float = param(-1.5, "x of the corridor's first cell in the field frame [m]", min=-20.0, max=20.0)
    row_spacing: float = param(1.0, "distance between crop rows [m]", min=0.2, max=3.0)
    plant_spacing: float = param(0.7, "mean distance between crop plants along a row [m]", min=0.05, max=3.0)
    plant_jitter: float = param(0.04, "std of plant positions around the nominal grid [m]", min=0.0, max=0.3)
    plant_size: float = param(0.45, "mean crop diameter [m]", min=0.02, max=1.2)
    plant_size_spread: float = param(0.06, "std of crop diameter [m]", min=0.0, max=0.5)
    missing_plant_probability: float = param(0.08, "probability that a crop plant is missing", min=0.0, max=1.0)
    large_plant_fraction: float = param(0.5, "sugarbeet: fraction of large rosettes", min=0.0, max=1.0)
    weed_density: float = param(6.0, "weeds per square metre", min=0.0, max=200.0)
    grass_fraction: float = param(0.5, "fraction of weeds that are grasses (rest broad-leaf)", min=0.0, max=1.0)
    weed_near_crop_fraction: float = param(0.25, "fraction of weeds placed touching a crop plant", min=0.0, max=1.0)
    withered_density: float = param(1.5, "withered leaves / patches per square metre (class UNKNOWN)", min=0.0, max=50.0)
    stone_density: float = param(0.8, "stones per square metre (class SOIL, own instance)", min=0.0, max=50.0)
    soil_roughness: float = param(0.012, "std of the soil's fractal height noise [m]", min=0.0, max=0.1)
    clod_density: float = param(25.0, "soil clods per square metre", min=0.0, max=500.0)
    furrow_depth: float = param(0.02, "depth of the furrows between rows [m]", min=0.0, max=0.2)
    soil_moisture: float = param(0.3, "mean wet-soil fraction (dark patches)", min=0.0, max=1.0)
    pothole_depth: float = param(0.12, "depth of the pothole(s) on the wheel track [m]", min=0.0, max=0.4)
    pothole_diameter: float = param(0.6, "diameter of the pothole(s) [m]", min=0.1, max=2.0)
    pothole_x: float = param(3.0, "x of the first pothole along the drive [m]", min=-20.0, max=60.0)
    pothole_count: int = param(1, "number of potholes on the wheel tracks", min=0, max=20)
    wheel_track: float = param(1.0, "lateral distance of the robot's wheel lanes (kept free of crop) [m]", min=0.3, max=3.0)


@dataclasses.dataclass(frozen=True)
class RobotConfig(_Validated):
    """A rigid four-wheel robot driving along the central row (base_link at the contact-plane centre)."""

    speed: float = param(0.4, "forward speed [m/s]", min=0.05, max=3.0)
    x_start: float = param(0.0, "start x of base_link in the field frame [m]", min=-20.0, max=60.0)
    lateral_wobble: float = param(0.03, "amplitude of the steering wobble across the row [m]", min=0.0, max=0.5)
    wobble_period: float = param(9.0, "period of the steering wobble [s]", min=1.0, max=120.0)
    wheelbase: float = param(0.8, "front-to-rear wheel distance [m]", min=0.2, max=3.0)
    track_width: float = param(1.0, "left-to-right wheel distance [m]", min=0.2, max=3.0)
    wheel_radius: float = param(0.15, "wheel radius (limits how deep a wheel sinks into a hole) [m]", min=0.02, max=1.0)
    odom_rate: float = param(50.0, "odometry rate [Hz]", min=1.0, max=500.0)
    odom_scale_error: float = param(0.015, "std of the wheel-odometry distance scale error", min=0.0, max=0.2)
    odom_yaw_rate_bias: float = param(0.0015, "std of the odometry yaw-rate bias [rad/s]", min=0.0, max=0.2)
    odom_noise: float = param(0.002, "std of the per-sample odometry position noise [m]", min=0.0, max=0.1)
    imu: bool = param(False, "simulate sensor_msgs/Imu")
    imu_rate: float = param(100.0, "IMU rate [Hz]", min=1.0, max=1000.0)
    imu_orientation_noise: float = param(0.003, "std of the IMU roll/pitch noise [rad]", min=0.0, max=0.2)


@dataclasses.dataclass(frozen=True)
class Vlp16Config(_Validated):
    """Velodyne VLP-16: 16 rings over +-15 deg, 0.2 deg azimuth steps at 10 Hz, mounted high and tilted."""

    mount: tuple = param((0.55, 0.0, 1.15, 0.0, 0.61, 0.0), "lidar_to_base [x,y,z,roll,pitch,yaw] (m, rad)")
    rate: float = param(10.0, "rotation rate [Hz]", min=5.0, max=20.0)
    azimuth_step_deg: float = param(0.2, "azimuth step between firings [deg]", min=0.1, max=1.0)
    range_noise: float = param(0.025, "std of the range noise [m]", min=0.0, max=0.2)
    dropout: float = param(0.01, "probability of a random missing return", min=0.0, max=1.0)
    min_range: float = param(0.4, "minimum range [m]", min=0.0, max=5.0)
    max_range: float = param(100.0, "maximum range [m]", min=1.0, max=300.0)
    organized: bool = param(True, "organized cloud (firings x 16 rings, NaN for no return) as the driver does")


@dataclasses.dataclass(frozen=True)
class LineScanConfig(_Validated):
    """A 2-D line-scan lidar in an inclined plane looking forward-down across the row (paper 000)."""

    mount: tuple = param((0.6, 0.0, 1.0, 0.0, 0.87, 0.0), "lidar_to_base [x,y,z,roll,pitch,yaw] (m, rad)")
    rate: float = param(25.0, "scan rate [Hz]", min=25.0, max=50.0)
    fov_deg: float = param(90.0, "total fan angle [deg]", min=10.0, max=270.0)
    step_deg: float = param(0.25, "angle increment [deg]", min=0.05, max=2.0)
    range_noise: float = param(0.012, "std of the range noise [m]", min=0.0, max=0.2)
    dropout: float = param(0.005, "probability of a random missing return", min=0.0, max=1.0)
    min_range: float = param(0.05, "minimum range [m]", min=0.0, max=5.0)
    max_range: float = param(30.0, "maximum range [m]", min=1.0, max=300.0)


@dataclasses.dataclass(frozen=True)
class CameraConfig(_Validated):
    """Downward-looking colour camera (pinhole + plumb_bob), raw Bayer RGGB by default."""

    mount: tuple = param(
        camera_mount(0.95, 0.0, 1.0, 65.0),
        "camera_to_base [x,y,z,roll,pitch,yaw] of the optical frame (z forward, x right, y down)",
    )
    width: int = param(640, "image width [px]", min=16, max=4096)
    height: int = param(480, "image height [px]", min=16, max=4096)
    focal: float = param(560.0, "focal length fx = fy [px] at 640 px width (scaled with width)", min=50.0, max=10000.0)
    distortion: tuple = param((-0.12, 0.06, 0.0006, -0.0004, -0.01), "plumb_bob k1, k2, t1, t2, k3")
    rate: float = param(10.0, "frame rate [Hz]", min=1.0, max=30.0)
    stamp_offset: float = param(0.013, "camera clock offset versus the lidar scan start [s]", min=-0.5, max=0.5)
    stamp_jitter: float = param(0.003, "std of the camera stamp jitter [s]", min=0.0, max=0.05)
    stamp_latency: float = param(0.0, "a frame's stamp is this long after its exposure (a driver that stamps frames "
                                 "when they arrive) [s]", min=0.0, max=0.5)
    bayer: bool = param(True, "publish bayer_rggb8 (else rgb8)")
    compression: str = param(
        "none", "publish the colour image as image_transport's compressed (CompressedImage 'jpeg' or 'png' on "
        "<image>/compressed, as a camera that debayers on board and a compressed bag give) instead of raw "
        "(bayer is then not used)",
        choices=("none", "jpeg", "png"))
    noise: float = param(2.0, "std of the pixel noise [8-bit levels]", min=0.0, max=30.0)


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """The whole simulation: field, robot, one lidar (vlp16 or linescan), camera, duration."""

    sensor: str = param("vlp16", "lidar type", choices=("vlp16", "linescan"))
    seconds: float = param(20.0, "duration of the drive [s]", min=0.1, max=600.0)
    start_time: float = param(1_700_000_000.0, "stamp of the first sample, day 0 [s since epoch]", min=1.0)
    field: FieldConfig = dataclasses.field(default_factory=FieldConfig)
    robot: RobotConfig = dataclasses.field(default_factory=RobotConfig)
    vlp16: Vlp16Config = dataclasses.field(default_factory=Vlp16Config)
    linescan: LineScanConfig = dataclasses.field(default_factory=LineScanConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)

    def __post_init__(self) -> None:
        validate(self)
        for name, kind in (("field", FieldConfig), ("robot", RobotConfig), ("vlp16", Vlp16Config),
                           ("linescan", LineScanConfig), ("camera", CameraConfig)):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"SimConfig.{name} must be a {kind.__name__}")
        end_x = self.robot.x_start + self.robot.speed * self.seconds
        if end_x + 1.5 > self.field.x_start + self.field.length:
            raise ConfigError(
                f"the drive ends at x={end_x:.1f} m but the field ends at "
                f"{self.field.x_start + self.field.length:.1f} m; lengthen the field or shorten the drive"
            )


_PRESET_FIELDS: dict[str, dict[str, Any]] = {
    "boxwood": dict(row_spacing=1.0, plant_spacing=0.7, plant_size=0.45, plant_size_spread=0.03,
                    missing_plant_probability=0.08, weed_density=6.0, wheel_track=1.0, furrow_depth=0.015),
    "sugarbeet": dict(row_spacing=0.5, plant_spacing=0.22, plant_size=0.25, plant_size_spread=0.06,
                      missing_plant_probability=0.1, large_plant_fraction=0.5, weed_density=12.0,
                      wheel_track=1.0, furrow_depth=0.03),
}


def field_preset(preset: str, **overrides: Any) -> FieldConfig:
    """A :class:`FieldConfig` with the preset's typical values, then ``overrides``."""
    if preset not in _PRESET_FIELDS:
        raise ConfigError(f"unknown field preset {preset!r} (choose from {list(PRESETS)})")
    values = dict(_PRESET_FIELDS[preset], preset=preset)
    values.update(overrides)
    return FieldConfig(**values)


def sim_config(preset: str = "boxwood", sensor: str = "vlp16", *, seconds: float = 20.0, seed: int = 1,
               day: int = 1, speed: float | None = None, **field_overrides: Any) -> SimConfig:
    """A complete :class:`SimConfig` for a preset; the field is lengthened if the drive needs it."""
    field = field_preset(preset, seed=seed, day=day, **field_overrides)
    robot = RobotConfig() if speed is None else RobotConfig(speed=speed)
    length_needed = robot.x_start + robot.speed * seconds + 4.0 - field.x_start
    if length_needed > field.length:
        field = dataclasses.replace(field, length=float(math.ceil(length_needed)))
    return SimConfig(sensor=sensor, seconds=seconds, field=field, robot=robot)


def config_to_dict(config: SimConfig) -> dict[str, Any]:
    """A JSON-able dict of the whole configuration (nested sections)."""
    return dataclasses.asdict(config)


def config_from_dict(values: dict[str, Any]) -> SimConfig:
    """Inverse of :func:`config_to_dict` (raises :class:`ConfigError` on unknown keys)."""
    sections = {"field": FieldConfig, "robot": RobotConfig, "vlp16": Vlp16Config, "linescan": LineScanConfig,
                "camera": CameraConfig}
    top: dict[str, Any] = {}
    try:
        for key, value in values.items():
            if key in sections:
                top[key] = sections[key](**value)
            else:
                top[key] = value
        return SimConfig(**top)
    except TypeError as err:
        raise ConfigError(f"bad simulator configuration: {err}") from err
