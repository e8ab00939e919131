"""Robot motion over the rough terrain: true 6-DoF pose, drifting wheel odometry and an optional IMU.

Frames and what the true pose means (used to score pose correction later):
* ``odom`` is the field frame itself (x along the rows, z = 0 the field datum: the level mean soil plane).
  The simulated odometry is initialised with the true start pose, so odometry and truth differ only by the
  odometry's drift and by the roll, pitch and z that odometry does not report.
* ``base_link`` is rigid with the chassis; its origin is the centre of the four wheel-contact points and its
  x-y plane is the least-squares plane through them (x forward, z up).  So on level ground base_link lies on
  the soil, and ``/sim/true_pose`` (= ``T_odom_base_link``) has z = height of the contact plane's centre over the
  datum, roll/pitch = tilt of the contact plane w.r.t. the datum (REP-103 rpy), x, y, yaw = the true planar pose.
* A wheel touches the terrain where the wheel circle (radius ``wheel_radius``) first meets the bare soil along
  its rolling direction, so a wheel sinks into a pothole only as far as its size allows.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from weedseg_ros.core.transforms import make_transform, rotation_from_rpy, rotation_to_quaternion
from weedseg_ros.errors import ConfigError
from weedseg_ros.sim.config import RobotConfig
from weedseg_ros.sim.field import Field

__all__ = ["Trajectory", "OdometrySamples", "ImuSamples", "odometry_drift_bound"]

_WHEEL_SAMPLES = 9
GRAVITY = 9.80665


@dataclasses.dataclass
class OdometrySamples:
    """Wheel odometry at ``stamps`` (s from the start): planar pose and body-frame twist."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    yaw_rate: np.ndarray


@dataclasses.dataclass
class ImuSamples:
    """IMU at ``t`` (s from the start): orientation quaternion (x, y, z, w), angular velocity, acceleration."""

    t: np.ndarray
    quaternion: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray


def odometry_drift_bound(config: RobotConfig, distance: np.ndarray, duration: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position bound [m], yaw bound [rad]) the odometry error stays within (4 sigma of the drift model)."""
    distance = np.asarray(distance, dtype=np.float64)
    duration = np.asarray(duration, dtype=np.float64)
    yaw_bound = 4.0 * config.odom_yaw_rate_bias * duration + 4.0 * 0.002 * np.sqrt(duration + 1e-9) + 1e-3
    pos_bound = 4.0 * config.odom_scale_error * distance + 0.5 * yaw_bound * distance + 6.0 * config.odom_noise + 0.005
    return pos_bound, yaw_bound


class Trajectory:
    """The robot's drive along the central row over ``field``: planar path + terrain contact -> 6-DoF truth."""

    def __init__(self, field: Field, config: RobotConfig, seed: int) -> None:
        if not isinstance(config, RobotConfig):
            raise ConfigError(f"Trajectory needs a RobotConfig, got {type(config).__name__}")
        self.field = field
        self.config = config
        self.rng = np.random.default_rng([seed, 0x0D0])
        self.phase = float(self.rng.uniform(0, 2 * np.pi))
        self.speed_phase = float(self.rng.uniform(0, 2 * np.pi))
        # Odometry error model: a constant scale error and yaw-rate bias per drive, plus white noise.
        self.scale_error = float(self.rng.normal(0.0, config.odom_scale_error))
        self.yaw_bias = float(self.rng.normal(0.0, config.odom_yaw_rate_bias))
        self.noise_seed = int(self.rng.integers(2**32))
        half_l, half_w = config.wheelbase / 2, config.track_width / 2
        # front-left, front-right, rear-left, rear-right offsets in the body frame
        self.wheels = np.array([[half_l, half_w], [half_l, -half_w], [-half_l, half_w], [-half_l, -half_w]])

    # ---------------------------------------------------------------- planar path
    def planar(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """True (x, y, yaw, forward speed, yaw rate) at times ``t`` [s]."""
        c = self.config
        t = np.asarray(t, dtype=np.float64)
        w = 2 * np.pi / c.wobble_period
        speed_wobble = 0.04 * c.speed
        x = c.x_start + c.speed * t + speed_wobble / (2 * w) * (np.sin(2 * w * t + self.speed_phase) - np.sin(self.speed_phase))
        dx = c.speed + speed_wobble * np.cos(2 * w * t + self.speed_phase)
        y = c.lateral_wobble * np.sin(w * t + self.phase)
        dy = c.lateral_wobble * w * np.cos(w * t + self.phase)
        ddx = -2 * w * speed_wobble * np.sin(2 * w * t + self.speed_phase)
        ddy = -c.lateral_wobble * w * w * np.sin(w * t + self.phase)
        yaw = np.arctan2(dy, dx)
        speed = np.hypot(dx, dy)
        yaw_rate = (dx * ddy - dy * ddx) / (speed * speed)
        return x, y, yaw, speed, yaw_rate

    def wheel_contacts(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """(N, 4, 3) contact points of the four wheels (body order FL, FR, RL, RR)."""
        r = self.config.wheel_radius
        cy, sy = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        wx = x[:, None] + cy * self.wheels[None, :, 0] - sy * self.wheels[None, :, 1]
        wy = y[:, None] + sy * self.wheels[None, :, 0] + cy * self.wheels[None, :, 1]
        s = np.linspace(-0.95 * r, 0.95 * r, _WHEEL_SAMPLES)
        sx = wx[..., None] + cy[..., None] * s
        sy_ = wy[..., None] + sy[..., None] * s
        ground = self.field.sample_ground(sx, sy_)
        # Height of the wheel's lowest point when resting on the terrain profile under it.
        lift = ground - (r - np.sqrt(r * r - s * s))
        z = lift.max(axis=-1)
        return np.stack([wx, wy, z], axis=-1)

    def poses(self, t: np.ndarray) -> np.ndarray:
        """True ``T_odom_base_link`` (N, 4, 4) at times ``t`` [s] (see the module docstring)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        x, y, yaw, _, _ = self.planar(t)
        contacts = self.wheel_contacts(x, y, yaw)
        z = contacts[..., 2]
        length, width = self.config.wheelbase, self.config.track_width
        # Least-squares plane through the 4 symmetric contacts: mean height, slope forward and leftward.
        z_mean = z.mean(axis=1)
        slope_fwd = ((z[:, 0] + z[:, 1]) - (z[:, 2] + z[:, 3])) / (2 * length)
        slope_left = ((z[:, 0] + z[:, 2]) - (z[:, 1] + z[:, 3])) / (2 * width)
        cy, sy = np.cos(yaw), np.sin(yaw)
        x_axis = np.stack([cy, sy, slope_fwd], axis=-1)
        x_axis /= np.linalg.norm(x_axis, axis=-1, keepdims=True)
        left = np.stack([-sy, cy, slope_left], axis=-1)
        normal = np.cross(x_axis, left)
        normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
        y_axis = np.cross(normal, x_axis)
        R = np.stack([x_axis, y_axis, normal], axis=-1)
        return make_transform(R, np.stack([x, y, z_mean], axis=-1))

    # ---------------------------------------------------------------- sensors of the robot itself
    def odometry(self, t: np.ndarray) -> OdometrySamples:
        """Wheel odometry (x, y, yaw drift; no z/roll/pitch) integrated at the given increasing times."""
        t = np.asarray(t, dtype=np.float64)
        x, y, yaw, speed, yaw_rate = self.planar(t)
        n = len(t)
        rng = np.random.default_rng([self.noise_seed, n])
        v_meas = speed * (1.0 + self.scale_error) + rng.normal(0, 0.005, n)
        w_meas = yaw_rate + self.yaw_bias + rng.normal(0, 0.002, n)
        dt = np.diff(t, prepend=t[0])
        # Midpoint integration of the measured twist from the true start pose.
        yaw_odom = yaw[0] + np.cumsum(np.r_[0.0, 0.5 * (w_meas[1:] + w_meas[:-1]) * dt[1:]])
        heading_mid = np.r_[yaw_odom[0], 0.5 * (yaw_odom[1:] + yaw_odom[:-1])]
        step = np.r_[0.0, 0.5 * (v_meas[1:] + v_meas[:-1]) * dt[1:]]
        x_odom = x[0] + np.cumsum(step * np.cos(heading_mid))
        y_odom = y[0] + np.cumsum(step * np.sin(heading_mid))
        x_odom = x_odom + rng.normal(0, self.config.odom_noise, n)
        y_odom = y_odom + rng.normal(0, self.config.odom_noise, n)
        return OdometrySamples(t=t, x=x_odom, y=y_odom, yaw=yaw_odom, v=v_meas, yaw_rate=w_meas)

    def imu(self, t: np.ndarray) -> ImuSamples:
        """IMU at base_link: noisy orientation (drifting yaw), angular velocity and specific force."""
        t = np.asarray(t, dtype=np.float64)
        n = len(t)
        rng = np.random.default_rng([self.noise_seed, n, 0x1A0])
        T = self.poses(t)
        R = T[:, :3, :3]
        sigma = self.config.imu_orientation_noise
        noise = rotation_from_rpy(rng.normal(0, sigma, n), rng.normal(0, sigma, n),
                                  self.yaw_bias * 0.3 * (t - t[0]) + rng.normal(0, sigma, n))
        R_meas = R @ noise
        quaternion = rotation_to_quaternion(R_meas)
        dt = np.gradient(t)
        dR = np.swapaxes(R[:-1], -1, -2) @ R[1:]  # body-frame increments
        omega = np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1) / 2
        omega = np.vstack([omega, omega[-1:]]) / dt[:, None] if n > 1 else np.zeros((n, 3))
        omega = omega + rng.normal(0, 0.003, (n, 3))
        gravity_body = np.einsum("nji,j->ni", R, np.array([0.0, 0.0, GRAVITY]))
        accel = gravity_body + rng.normal(0, 0.05, (n, 3))
        return ImuSamples(t=t, quaternion=quaternion, angular_velocity=omega, linear_acceleration=accel)
