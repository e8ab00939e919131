"""Colour camera rendering by ray casting the field, with the label mask from the same rays.

Every raw pixel's ray comes from :meth:`PinholeCamera.pixel_rays` (undistortion done once), so projecting a
3-D point with :meth:`PinholeCamera.project` lands on the pixel that saw it.  Pixel value:
``albedo (bilinear, texture baked in) x (sun x max(0, n.s) x cast-shadow x cloud-shadow + sky x (0.55 + 0.45 n_z)
x ambient occlusion)``, then exposure, vignetting, shot + read noise, sRGB-like gamma, 8 bits.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.labels import NO_LABEL
from weedseg_ros.sim.config import CameraConfig
from weedseg_ros.sim.field import Field
from weedseg_ros.sim.illumination import Illumination, sun_visibility
from weedseg_ros.sim.raycast import HeightmapRaycaster

__all__ = ["CameraRenderer", "RenderedFrame", "camera_model"]

_LUT_SIZE = 4096
# sRGB-like encoding of linear [0, 1] to 8 bits.
_GAMMA_LUT = np.round(255.0 * np.linspace(0.0, 1.0, _LUT_SIZE) ** (1.0 / 2.2)).astype(np.uint8)


def camera_model(config: CameraConfig) -> PinholeCamera:
    """The simulated camera's intrinsics (focal length scales with the image width)."""
    f = config.focal * config.width / 640.0
    cx = (config.width - 1) / 2.0 + 0.011 * config.width
    cy = (config.height - 1) / 2.0 - 0.008 * config.height
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return PinholeCamera(config.width, config.height, K, tuple(config.distortion), "plumb_bob")


@dataclasses.dataclass
class RenderedFrame:
    """One rendered image and its ground truth."""

    rgb: np.ndarray  # (H, W, 3) uint8
    label: np.ndarray  # (H, W) uint8 class codes, NO_LABEL where a pixel sees nothing
    instance: np.ndarray  # (H, W) uint16
    depth: np.ndarray  # (H, W) float32 distance along the ray [m], inf where nothing


class CameraRenderer:
    """Renders ``field`` under ``light`` through ``camera``."""

    def __init__(self, field: Field, caster: HeightmapRaycaster, camera: PinholeCamera, light: Illumination,
                 config: CameraConfig) -> None:
        self.field, self.caster, self.camera, self.light, self.config = field, caster, camera, light, config
        rays = camera.pixel_rays()
        self.height, self.width = rays.shape[:2]
        self.valid_ray = np.isfinite(rays).all(axis=-1).reshape(-1)
        self.rays = np.where(np.isfinite(rays), rays, 0.0).reshape(-1, 3).astype(np.float32)
        u, v = np.meshgrid(np.linspace(-1, 1, self.width), np.linspace(-1, 1, self.height))
        self.vignette = (1.0 - 0.22 * (u * u + v * v) / 2.0).astype(np.float32)[..., None]
        self.sun_visible = sun_visibility(field, light)
        self.sun_dir = light.sun_direction.astype(np.float32)
        self.normals_flat = field.normals.reshape(-1, 3)
        self.ambient_flat = field.ambient.reshape(-1)
        self.height_flat = field.height.reshape(-1)
        self.wall_noise = np.exp(np.random.default_rng([field.config.seed, 0x3A11]).normal(0.0, 0.45, 65536)).astype(np.float32)
        # Exposure and vignetting folded into the albedo scale once.
        self.vignette = self.vignette * np.float32(light.exposure)

    def render(self, T_world_cam: np.ndarray, t_s: float, rng: np.random.Generator) -> RenderedFrame:
        """Image seen from ``T_world_cam`` (optical frame) at time ``t_s`` [s]; noise from ``rng``."""
        f = self.field
        R, origin = T_world_cam[:3, :3], T_world_cam[:3, 3]
        dirs = (self.rays @ R.T.astype(np.float32)).astype(np.float64)
        hits = self.caster.cast(np.broadcast_to(origin, dirs.shape), dirs)
        ok = hits.in_map & self.valid_ray
        t = np.where(ok, hits.t, np.inf)
        points = origin[None, :] + dirs * np.where(ok, t, 0.0)[:, None]
        shape = (self.height, self.width)
        # Bilinear albedo at the continuous hit position (mixed pixels at edges, like a real lens).
        map_x = ((points[:, 0] - f.x0) / f.cell - 0.5).astype(np.float32).reshape(shape)
        map_y = ((points[:, 1] - f.y0) / f.cell - 0.5).astype(np.float32).reshape(shape)
        albedo = cv2.remap(f.albedo, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        cells = np.maximum(hits.iy, 0) * f.shape[1] + np.maximum(hits.ix, 0)
        normal = np.take(self.normals_flat, cells, axis=0)
        sun_vis = cv2.remap(self.sun_visible, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)
        ambient = np.take(self.ambient_flat, cells)
        # Cloud shadows vary over metres: evaluate on a coarse pixel grid and interpolate.
        step = 16
        coarse = points.reshape(shape + (3,))[::step, ::step]
        cloud = self.light.sun_fraction(coarse[..., 0], coarse[..., 1], t_s).astype(np.float32)
        cloud = cv2.resize(cloud, (self.width, self.height), interpolation=cv2.INTER_LINEAR).reshape(-1)
        direct = np.maximum(normal @ self.sun_dir, 0.0) * sun_vis * cloud
        sky = (0.55 + 0.45 * normal[:, 2]) * ambient
        irradiance = direct[:, None] * self.light.sun_rgb[None, :] + sky[:, None] * self.light.sky_rgb[None, :]
        linear = albedo.reshape(-1, 3) * irradiance
        # Side walls of tall columns (the flanks of plants under their crown): darker further down, with a
        # leafy variation along the height so a flank is not a stretched copy of its top cell.
        wall = np.maximum(np.take(self.height_flat, cells) - points[:, 2], 0.0)
        on_wall = wall > 0.004
        if on_wall.any():
            zbin = np.floor(points[on_wall, 2] / 0.008).astype(np.int64)
            key = (cells[on_wall].astype(np.int64) * 2654435761 + zbin * 40503) & (self.wall_noise.size - 1)
            factor = (0.35 + 0.65 * np.exp(-wall[on_wall] / 0.12)) * self.wall_noise[key]
            linear[on_wall] *= factor[:, None].astype(np.float32)
        linear = linear.reshape(shape + (3,)) * self.vignette
        # Sensor noise in linear space: shot noise grows with the signal, plus read noise; then gamma via a LUT.
        sigma = np.sqrt(linear * np.float32(0.0008) + np.float32((self.config.noise / 255.0) ** 2))
        linear += rng.standard_normal(linear.shape, dtype=np.float32) * sigma
        codes = np.clip(linear * np.float32(_LUT_SIZE - 1), 0, _LUT_SIZE - 1).astype(np.uint16)
        rgb = _GAMMA_LUT[codes]
        ok_img = ok.reshape(shape)
        rgb[~ok_img] = 0
        label = np.where(ok, np.take(f.label.reshape(-1), cells), NO_LABEL).astype(np.uint8).reshape(shape)
        instance = np.where(ok, np.take(f.instance.reshape(-1), cells), 0).astype(np.uint16).reshape(shape)
        return RenderedFrame(rgb=rgb, label=label, instance=instance, depth=t.astype(np.float32).reshape(shape))
