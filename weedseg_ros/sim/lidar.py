"""Lidar models: a VLP-16 (velodyne_pointcloud layout + ground truth) and an inclined 2-D line scanner.

Both cast their rays from the sensor pose *at each firing*, so the robot's motion during a sweep is in the
data, and report points in the sensor frame at the firing instant (as the drivers do, no de-skewing).
Intensity follows the material's 905 nm reflectivity times an incidence term, quantised like the VLP-16's
calibrated 0-100 diffuse scale; returns are lost at random, below the minimum range, beyond the maximum
range, and when the echo is too weak.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from weedseg_ros.core.labels import NO_LABEL, SOIL
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy
from weedseg_ros.sim.config import LineScanConfig, Vlp16Config
from weedseg_ros.sim.field import Field
from weedseg_ros.sim.motion import Trajectory
from weedseg_ros.sim.raycast import HeightmapRaycaster

__all__ = [
    "VLP16_ELEVATIONS_DEG",
    "VLP16_DTYPE",
    "SCAN_POINTS_DTYPE",
    "Vlp16Model",
    "LineScanModel",
    "LineScan",
    "surface_response",
]

# Laser id order of the VLP-16 (firing order) and their elevation angles.
VLP16_ELEVATIONS_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
_VLP16_LASER_DT = 2.304e-6  # time between two lasers of a firing sequence [s]

# velodyne_pointcloud (ROS 2) point layout, then the simulator's ground truth appended (point_step 25).
VLP16_DTYPE = np.dtype({
    "names": ["x", "y", "z", "intensity", "ring", "time", "gt_label", "gt_instance"],
    "formats": [np.float32, np.float32, np.float32, np.float32, np.uint16, np.float32, np.uint8, np.uint16],
    "offsets": [0, 4, 8, 12, 16, 18, 22, 23],
    "itemsize": 25,
})
SCAN_POINTS_DTYPE = np.dtype({
    "names": ["x", "y", "z", "intensity", "time", "gt_label", "gt_instance"],
    "formats": [np.float32, np.float32, np.float32, np.float32, np.float32, np.uint8, np.uint16],
    "offsets": [0, 4, 8, 12, 16, 20, 21],
    "itemsize": 23,
})

_SOIL_REFLECTIVITY = 0.28


@dataclasses.dataclass
class SurfaceResponse:
    """What the surface returns for each ray: true range, class, instance, reflectivity, incidence cosine."""

    t: np.ndarray
    label: np.ndarray
    instance: np.ndarray
    reflectivity: np.ndarray
    cos_incidence: np.ndarray


def surface_response(field: Field, caster: HeightmapRaycaster, origins: np.ndarray, directions: np.ndarray,
                     max_range: float) -> SurfaceResponse:
    """Cast rays and look up the hit cell's ground truth and material (plain soil beyond the field)."""
    hits = caster.cast(origins, directions, max_range=max_range)
    n = len(hits.t)
    label = np.full(n, NO_LABEL, np.uint8)
    instance = np.zeros(n, np.uint16)
    reflect = np.zeros(n, np.float32)
    cos_inc = np.ones(n, np.float32)
    inside = hits.in_map
    iy, ix = hits.iy[inside], hits.ix[inside]
    label[inside] = field.label[iy, ix]
    instance[inside] = field.instance[iy, ix]
    reflect[inside] = field.reflectivity[iy, ix]
    normals = field.normals[iy, ix]
    cos_inc[inside] = np.abs(np.einsum("ij,ij->i", normals, directions[inside]))
    outside = hits.hit & ~inside
    label[outside] = SOIL
    reflect[outside] = _SOIL_REFLECTIVITY
    cos_inc[outside] = np.abs(directions[outside, 2])
    return SurfaceResponse(hits.t, label, instance, reflect, cos_inc)


def _measure(resp: SurfaceResponse, rng: np.random.Generator, range_noise: float, dropout: float,
             min_range: float, max_range: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(measured range or NaN, intensity, valid) with noise, dropouts and weak-echo losses."""
    n = len(resp.t)
    ranges = resp.t + rng.normal(0.0, range_noise, n)
    intensity = resp.reflectivity * (0.3 + 0.7 * resp.cos_incidence) * 100.0
    intensity = np.clip(np.round(intensity + rng.normal(0.0, 1.5, n)), 0.0, 255.0).astype(np.float32)
    weak = intensity * np.minimum(1.0, (20.0 / np.maximum(resp.t, 1e-3)) ** 2) < 1.0
    valid = np.isfinite(resp.t) & (ranges >= min_range) & (ranges <= max_range) & ~weak & (rng.random(n) >= dropout)
    return np.where(valid, ranges, np.nan), intensity, valid


class Vlp16Model:
    """Simulates VLP-16 sweeps over ``field`` while the robot follows ``trajectory``."""

    def __init__(self, field: Field, trajectory: Trajectory, config: Vlp16Config, caster: HeightmapRaycaster,
                 seed: int) -> None:
        self.field, self.trajectory, self.config, self.caster = field, trajectory, config, caster
        self.seed = seed
        self.T_base_lidar = extrinsic_from_xyzrpy(config.mount)
        self.firings = int(round(360.0 / config.azimuth_step_deg))
        self.firing_period = 1.0 / (config.rate * self.firings)
        elev = np.radians(VLP16_ELEVATIONS_DEG)
        self.ring_of_laser = np.argsort(np.argsort(VLP16_ELEVATIONS_DEG)).astype(np.uint16)
        self.laser_of_ring = np.argsort(VLP16_ELEVATIONS_DEG)
        # Clockwise rotation seen from above (the driver's azimuth grows clockwise: angle in x-y is -azimuth).
        phi = -np.radians(np.arange(self.firings) * config.azimuth_step_deg)
        ce, se = np.cos(elev), np.sin(elev)
        self.directions = np.stack(
            [ce[None, :] * np.cos(phi)[:, None], ce[None, :] * np.sin(phi)[:, None], np.broadcast_to(se, (self.firings, 16))],
            axis=-1,
        )  # (firings, lasers, 3) in the lidar frame
        self.time_offsets = (np.arange(self.firings)[:, None] * self.firing_period
                             + np.arange(16)[None, :] * _VLP16_LASER_DT)

    def scan(self, index: int, start_s: float) -> np.ndarray:
        """Sweep ``index`` starting at ``start_s`` [s]: organized (firings, 16 rings) or flat VLP16_DTYPE array."""
        c = self.config
        rng = np.random.default_rng([self.seed, index, 0x1D4])
        firing_t = start_s + np.arange(self.firings) * self.firing_period
        T_world_lidar = self.trajectory.poses(firing_t) @ self.T_base_lidar
        R, origin = T_world_lidar[:, :3, :3], T_world_lidar[:, :3, 3]
        dirs_world = np.einsum("fij,flj->fli", R, self.directions).reshape(-1, 3)
        origins = np.repeat(origin, 16, axis=0)
        resp = surface_response(self.field, self.caster, origins, dirs_world, c.max_range + 1.0)
        ranges, intensity, valid = _measure(resp, rng, c.range_noise, c.dropout, c.min_range, c.max_range)
        local = self.directions.reshape(-1, 3) * ranges[:, None]
        out = np.zeros(self.firings * 16, VLP16_DTYPE)
        out["x"], out["y"], out["z"] = local[:, 0], local[:, 1], local[:, 2]
        out["intensity"] = np.where(valid, intensity, 0.0)
        out["ring"] = np.tile(self.ring_of_laser, self.firings)
        out["time"] = self.time_offsets.reshape(-1)
        out["gt_label"] = np.where(valid, resp.label, NO_LABEL)
        out["gt_instance"] = np.where(valid, resp.instance, 0)
        out = out.reshape(self.firings, 16)[:, self.laser_of_ring]  # columns in ring order
        if c.organized:
            return np.ascontiguousarray(out)
        flat = out.reshape(-1)
        return np.ascontiguousarray(flat[np.isfinite(flat["x"])])


@dataclasses.dataclass
class LineScan:
    """One line scan: per-beam ranges (inf = no return), intensities, and the gt point cloud."""

    ranges: np.ndarray  # float32 (beams,)
    intensities: np.ndarray  # float32 (beams,)
    points: np.ndarray  # SCAN_POINTS_DTYPE (beams,), NaN where no return


class LineScanModel:
    """A 2-D scanner whose beams lie in the x-y plane of its (pitched) frame, swept at ``rate``."""

    def __init__(self, field: Field, trajectory: Trajectory, config: LineScanConfig, caster: HeightmapRaycaster,
                 seed: int) -> None:
        self.field, self.trajectory, self.config, self.caster = field, trajectory, config, caster
        self.seed = seed
        self.T_base_laser = extrinsic_from_xyzrpy(config.mount)
        half = np.radians(config.fov_deg) / 2
        self.angle_increment = float(np.radians(config.step_deg))
        self.beams = int(round(2 * half / self.angle_increment)) + 1
        self.angle_min = -half
        self.angles = self.angle_min + np.arange(self.beams) * self.angle_increment
        self.angle_max = float(self.angles[-1])
        self.scan_time = 1.0 / config.rate
        # The mirror turns a full circle per scan; the fan is the part facing the ground.
        self.time_increment = self.scan_time * self.angle_increment / (2 * np.pi)
        self.directions = np.stack([np.cos(self.angles), np.sin(self.angles), np.zeros(self.beams)], axis=-1)

    def scan(self, index: int, start_s: float) -> LineScan:
        c = self.config
        rng = np.random.default_rng([self.seed, index, 0x15C])
        beam_t = start_s + np.arange(self.beams) * self.time_increment
        T = self.trajectory.poses(beam_t) @ self.T_base_laser
        dirs_world = np.einsum("bij,bj->bi", T[:, :3, :3], self.directions)
        resp = surface_response(self.field, self.caster, T[:, :3, 3], dirs_world, c.max_range + 1.0)
        ranges, intensity, valid = _measure(resp, rng, c.range_noise, c.dropout, c.min_range, c.max_range)
        points = np.zeros(self.beams, SCAN_POINTS_DTYPE)
        local = self.directions * ranges[:, None]
        points["x"], points["y"], points["z"] = local[:, 0], local[:, 1], local[:, 2]
        points["intensity"] = np.where(valid, intensity, 0.0)
        points["time"] = beam_t - start_s
        points["gt_label"] = np.where(valid, resp.label, NO_LABEL)
        points["gt_instance"] = np.where(valid, resp.instance, 0)
        return LineScan(
            ranges=np.where(valid, ranges, np.inf).astype(np.float32),
            intensities=np.where(valid, intensity, 0.0).astype(np.float32),
            points=points,
        )
