"""Synthetic lidar scenes with a known ground pose, shared by the ground/integrator tests and benchmarks.

A flat ground (z = 0 of base_footprint) with rows of boxwood-like spheres is ray-cast from a lidar mounted on
base_link; base_link stands at a known roll/pitch/height over the ground.  ``vlp16_scan`` gives an organized
(1800, 16) Velodyne-layout cloud (x, y, z, intensity, ring, time; NaN for no return) and ``line_scan`` the
points of a single scan plane (z = 0 in the lidar frame).
"""

from __future__ import annotations

import numpy as np

from weedseg_ros.core.transforms import extrinsic_from_xyzrpy, make_transform, rotation_from_rpy

VELODYNE_DTYPE = np.dtype({
    "names": ["x", "y", "z", "intensity", "ring", "time"],
    "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
    "offsets": [0, 4, 8, 12, 16, 18],
    "itemsize": 22,
})
# A lidar 0.9 m above base_link, 0.5 m forward, tilted down 0.3 rad (the paper 001 robot's lidars look down).
MOUNT = (0.5, 0.0, 0.9, 0.0, 0.3, 0.0)
NOMINAL_HEIGHT = 0.3


def boxwood_rows(rng: np.random.Generator, *, rows=(-1.2, 0.0, 1.2), spacing: float = 0.9,
                 x_range=(-12.0, 14.0)) -> np.ndarray:
    """Spheres (S, 4: cx, cy, cz, radius) in base_footprint: rows along x, slightly sunk into the ground."""
    spheres = []
    for y in rows:
        xs = np.arange(x_range[0], x_range[1], spacing)
        radius = rng.uniform(0.28, 0.42, xs.size)
        cy = y + rng.normal(0.0, 0.05, xs.size)
        spheres.append(np.stack([xs + rng.normal(0, 0.05, xs.size), cy, 0.8 * radius, radius], 1))
    return np.concatenate(spheres)


def _cast(origin: np.ndarray, directions: np.ndarray, spheres: np.ndarray, max_range: float) -> np.ndarray:
    """Distance along each unit ray (footprint frame) to the ground or the first sphere; inf for no hit."""
    t_ground = np.where(directions[:, 2] < -1e-9, -origin[2] / np.minimum(directions[:, 2], -1e-9), np.inf)
    best = t_ground
    if spheres.size:
        oc = origin[None, :] - spheres[:, :3]  # (S, 3)
        b = directions @ oc.T  # (N, S)
        c = np.sum(oc * oc, axis=1) - spheres[:, 3] ** 2
        disc = b * b - c[None, :]
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        t = np.where((disc > 0) & (t > 0), t, np.inf)
        best = np.minimum(best, t.min(axis=1))
    return np.where(best <= max_range, best, np.inf)


def T_footprint_lidar(roll: float, pitch: float, z: float, mount=MOUNT) -> np.ndarray:
    return make_transform(rotation_from_rpy(roll, pitch, 0.0), (0.0, 0.0, z)) @ extrinsic_from_xyzrpy(mount)


def vlp16_scan(roll: float, pitch: float, z: float, *, seed: int = 0, spheres: np.ndarray | None = None,
               noise: float = 0.01, dropout: float = 0.02, firings: int = 1800, mount=MOUNT) -> np.ndarray:
    """Organized (firings, 16) VLP-16-layout cloud in the lidar frame for base_link at (roll, pitch, z)."""
    rng = np.random.default_rng(seed)
    if spheres is None:
        spheres = boxwood_rows(rng)
    elevation = np.deg2rad(np.arange(-15.0, 16.0, 2.0))
    azimuth = np.linspace(-np.pi, np.pi, firings, endpoint=False)
    el, az = np.meshgrid(elevation, azimuth)  # (firings, 16)
    d_lidar = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    T = T_footprint_lidar(roll, pitch, z, mount)
    d_fp = d_lidar @ T[:3, :3].T
    rng_dist = _cast(T[:3, 3], d_fp, spheres, 60.0)
    rng_dist = rng_dist + rng.normal(0.0, noise, rng_dist.shape)
    rng_dist[rng.random(rng_dist.shape) < dropout] = np.inf
    points = np.where(np.isfinite(rng_dist)[:, None], d_lidar * np.where(np.isfinite(rng_dist), rng_dist, 0.0)[:, None],
                      np.nan)
    cloud = np.zeros((firings, 16), dtype=VELODYNE_DTYPE)
    cloud["x"], cloud["y"], cloud["z"] = (points[:, i].reshape(firings, 16) for i in range(3))
    cloud["intensity"] = rng.uniform(0, 100, (firings, 16))
    cloud["ring"] = np.arange(16)[None, :]
    cloud["time"] = (np.arange(firings) * (0.1 / firings))[:, None]
    return cloud


LINE_MOUNT = (0.4, 0.0, 0.9, 0.0, 0.6, 0.0)  # a line scanner looking forward-down at ~0.6 rad


def line_scan(roll: float, pitch: float, z: float, *, seed: int = 0, noise: float = 0.005, beams: int = 541,
              spheres: np.ndarray | None = None, mount=LINE_MOUNT) -> np.ndarray:
    """Flat cloud (x, y, z=0, intensity, range, time) of one line scan (scan plane = lidar x-y plane)."""
    rng = np.random.default_rng(seed)
    if spheres is None:
        spheres = boxwood_rows(rng, rows=(0.0,), spacing=1.5, x_range=(1.0, 6.0))
    angle = np.linspace(-np.deg2rad(60), np.deg2rad(60), beams)
    d_lidar = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], -1)
    T = T_footprint_lidar(roll, pitch, z, mount)
    dist = _cast(T[:3, 3], d_lidar @ T[:3, :3].T, spheres, 20.0) + rng.normal(0.0, noise, beams)
    ok = np.isfinite(dist)
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("range", "<f4"),
                      ("time", "<f4")])
    cloud = np.zeros(int(ok.sum()), dtype=dtype)
    cloud["x"], cloud["y"] = (d_lidar[ok, i] * dist[ok] for i in range(2))
    cloud["intensity"] = rng.uniform(0, 1, cloud.size)
    cloud["range"] = dist[ok]
    cloud["time"] = np.linspace(0, 0.025, beams)[ok]
    return cloud
