"""Colour lidar points from a camera image, with an image-space z-buffer occlusion test.

Pipeline (vectorised, one call per image):

1. transform the cloud (odom frame) into the camera optical frame with ``T_cam_odom``;
2. project with :meth:`PinholeCamera.project` — raw (distorted) image via K and D, or the rectified
   image via R and P — giving ``u, v`` and "in front of the camera and inside the image";
3. occlusion test: every in-image point writes its depth into a coarse z-buffer (cells of
   ``zbuffer_cell_px`` pixels, per-cell minimum with ``np.minimum.at``).  Lidar points are sparse, so
   a nearer surface is a set of dots with background showing between them; each occupied cell is
   therefore *splatted*: its depth is spread (min-filter, ``cv2.erode``) over a square whose half-width
   is the pixel size of a disc of radius ``splat_radius_m`` at that depth — near points cover more
   pixels, as surfaces do.  A point is visible when
   ``depth <= local_min_depth * (1 + depth_tolerance_rel) + depth_tolerance_abs``.
   Soil seen "through" the gaps of a boxwood ball's points thus does not take the ball's colour;
4. sample the image (nearest pixel or bilinear) at visible points and store the colour as the RViz
   FLOAT32 ``rgb`` field.

Output: every input field kept, plus ``rgb`` (FLOAT32, packed 0x00RRGGBB, 0 where not visible), ``u``,
``v`` (FLOAT32 pixel coordinates, NaN where no projection exists) and, unless ``drop_invalid``, a UINT8
``visible`` flag.  With ``drop_invalid`` the result keeps visible points only (and is flat).

Tuning: ``splat_radius_m`` should be about half the largest gap between neighbouring points on an
occluding surface (integrated line scans: half the scan spacing).  Too small lets background leak
through foreground; too large hides a thin halo of background around each foreground silhouette.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import cv2
import numpy as np

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.cloud import drop_fields, finite_mask, require_xyz, transform_points, with_fields, xyz
from weedseg_ros.core.colour import pack_rgb_float
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.transforms import check_transform
from weedseg_ros.errors import ConfigError, ImageFormatError, TransformError

__all__ = ["CameraMountConfig", "ColouriserConfig", "ColouriseStats", "Colouriser", "SAMPLING_MODES", "sample_nearest"]

SAMPLING_MODES = ("nearest", "bilinear")
ADDED_FIELDS = {"rgb": np.float32, "u": np.float32, "v": np.float32, "visible": np.uint8}


@dataclasses.dataclass(frozen=True)
class ColouriserConfig:
    """How points are projected, tested for occlusion and coloured."""

    rectified: bool = param(
        False, "project onto the rectified image (R, P) instead of the raw distorted image (K, D)"
    )
    occlusion_test: bool = param(True, "z-buffer test: points hidden behind nearer points get no colour")
    zbuffer_cell_px: int = param(2, "z-buffer cell size in pixels (coarser is faster)", min=1, max=64, advanced=True)
    splat_radius_m: float = param(
        0.012,
        "radius (m) each point covers when it occludes; about half the largest point gap on a surface",
        min=0.0, max=1.0, advanced=True
    )
    min_splat_px: int = param(2, "smallest occluding half-width in pixels (far points)", min=0, max=256, advanced=True)
    max_splat_px: int = param(24, "largest occluding half-width in pixels (near points)", min=0, max=256, advanced=True)
    depth_tolerance_rel: float = param(
        0.03, "visible if depth <= local min depth * (1 + rel) + abs: the relative part", min=0.0, max=10.0, advanced=True
    )
    depth_tolerance_abs: float = param(0.03, "the absolute part (m) of the depth tolerance", min=0.0, max=100.0, advanced=True)
    drop_invalid: bool = param(
        True, "drop points outside the image or occluded (else keep them, flagged by a UINT8 'visible' field): "
        "a point without a colour cannot be classified by colour and texture"
    )
    min_depth: float = param(0.05, "points nearer than this (m, along the optical axis) are ignored", min=0.0, advanced=True)
    sampling: str = param("nearest", "image sampling at the projected point", choices=SAMPLING_MODES, advanced=True)

    def __post_init__(self) -> None:
        validate(self)
        if self.min_splat_px > self.max_splat_px:
            raise ConfigError(
                f"ColouriserConfig.min_splat_px={self.min_splat_px} exceeds max_splat_px={self.max_splat_px}"
            )


@dataclasses.dataclass(frozen=True)
class CameraMountConfig:
    """Where the camera sits on the robot: the ``T_base_cam`` of the colourisation."""

    camera_to_base: tuple[float, ...] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        "camera optical frame pose in base_link: x, y, z [m], roll, pitch, yaw [rad] (the calibration)")

    def __post_init__(self) -> None:
        validate(self)
        if len(self.camera_to_base) != 6:
            raise ConfigError(f"CameraMountConfig.camera_to_base={list(self.camera_to_base)} must be 6 numbers "
                              "[x, y, z, roll, pitch, yaw]")


@dataclasses.dataclass(frozen=True)
class ColouriseStats:
    """Counts from one :meth:`Colouriser.colourise` call (for diagnostics)."""

    points: int = 0
    non_finite: int = 0
    behind_camera: int = 0  # finite, but not in front of the camera (depth <= min_depth)
    outside_image: int = 0  # in front of the camera but outside the image (or beyond the lens' range)
    in_image: int = 0
    occluded: int = 0  # in the image but hidden behind nearer points
    visible: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


def _check_image(rgb_image: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    image = np.asarray(rgb_image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ImageFormatError(f"expected an (H, W, 3) uint8 RGB image, got {image.dtype} {image.shape}")
    width, height = camera.image_size
    if image.shape[:2] != (height, width):
        raise ImageFormatError(
            f"image is {image.shape[1]}x{image.shape[0]} but the camera model is {width}x{height}"
        )
    return np.ascontiguousarray(image)


def _check_transform(T_cam_odom: np.ndarray) -> np.ndarray:
    T = check_transform(T_cam_odom)
    if T.shape != (4, 4):
        raise TransformError(f"T_cam_odom must be one 4x4 matrix, got shape {T.shape}")
    return T


def sample_nearest(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``image`` (H, W[, C]) at the pixels nearest (u, v), clipped to the image (the colouriser's 'nearest' sampling)."""
    height, width = image.shape[:2]
    col = np.clip(np.rint(u).astype(np.intp), 0, width - 1)
    row = np.clip(np.rint(v).astype(np.intp), 0, height - 1)
    return image[row, col]


def _sample_bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    height, width = image.shape[:2]
    u = np.clip(u, 0.0, width - 1.0)
    v = np.clip(v, 0.0, height - 1.0)
    col0 = np.minimum(np.floor(u).astype(np.intp), width - 1)
    row0 = np.minimum(np.floor(v).astype(np.intp), height - 1)
    col1 = np.minimum(col0 + 1, width - 1)
    row1 = np.minimum(row0 + 1, height - 1)
    fu = (u - col0).astype(np.float32)[:, None]
    fv = (v - row0).astype(np.float32)[:, None]
    top = image[row0, col0] * (1.0 - fu) + image[row0, col1] * fu
    bottom = image[row1, col0] * (1.0 - fu) + image[row1, col1] * fu
    return np.clip(np.rint(top * (1.0 - fv) + bottom * fv), 0, 255).astype(np.uint8)


class Colouriser:
    """Projects clouds into a camera image; see the module docstring for the method."""

    def __init__(self, config: ColouriserConfig | None = None) -> None:
        self.config = config if config is not None else ColouriserConfig()
        self.last_stats = ColouriseStats()

    def colourise(
        self,
        cloud_odom: np.ndarray,
        rgb_image: np.ndarray,
        camera: PinholeCamera,
        T_cam_odom: np.ndarray,
        *,
        select: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> np.ndarray:
        """Cloud with ``rgb``, ``u``, ``v`` (and ``visible``) added; counts are left in ``last_stats``.

        ``select(visible) -> row mask``, given, chooses the points to keep (flat, with the ``visible`` flag)
        instead of ``drop_invalid``: e.g. the points seen now or by an earlier image.
        """
        cfg = self.config
        require_xyz(cloud_odom)
        image = _check_image(rgb_image, camera)
        T = _check_transform(T_cam_odom)

        flat = cloud_odom.reshape(-1)
        n = flat.shape[0]
        finite = finite_mask(flat)
        points_cam = transform_points(T, xyz(flat))
        uv, in_image = camera.project(points_cam, rectified=cfg.rectified, min_depth=cfg.min_depth)
        depth = points_cam[:, 2]
        if cfg.rectified:
            axis = camera.R[2]  # depth along the rectified optical axis (elementwise: no BLAS call)
            depth = points_cam[:, 0] * axis[0] + points_cam[:, 1] * axis[1] + points_cam[:, 2] * axis[2]
        with np.errstate(invalid="ignore"):
            in_front = finite & (depth > cfg.min_depth)
        in_image = in_image & in_front

        visible = in_image.copy()
        if cfg.occlusion_test and np.any(in_image):
            idx = np.flatnonzero(in_image)
            visible[idx] = self._unoccluded(uv[idx, 0], uv[idx, 1], depth[idx], camera)

        rgb = np.zeros(n, dtype=np.float32)
        if np.any(visible):
            vis = np.flatnonzero(visible)
            sampler = _sample_bilinear if cfg.sampling == "bilinear" else sample_nearest
            rgb[vis] = pack_rgb_float(sampler(image, uv[vis, 0], uv[vis, 1]))

        n_in_image = int(np.count_nonzero(in_image))
        n_visible = int(np.count_nonzero(visible))
        n_front = int(np.count_nonzero(in_front))
        self.last_stats = ColouriseStats(
            points=n,
            non_finite=int(n - np.count_nonzero(finite)),
            behind_camera=int(np.count_nonzero(finite) - n_front),
            outside_image=n_front - n_in_image,
            in_image=n_in_image,
            occluded=n_in_image - n_visible,
            visible=n_visible,
        )

        fields = {"rgb": rgb, "u": uv[:, 0].astype(np.float32), "v": uv[:, 1].astype(np.float32)}
        if select is not None:
            keep = np.asarray(select(visible), bool)
            fields["visible"] = visible.astype(np.uint8)
            base = flat[keep]
            fields = {name: values[keep] for name, values in fields.items()}
        elif not cfg.drop_invalid:
            fields["visible"] = visible.astype(np.uint8)
            base = cloud_odom
        else:
            base = flat[visible]
            fields = {name: values[visible] for name, values in fields.items()}
        clashing = [
            name for name in ADDED_FIELDS
            if name in (base.dtype.names or ()) and base.dtype[name] != np.dtype(ADDED_FIELDS[name])
        ]
        if clashing:  # e.g. an input 'rgb' of another type: replace it rather than cast bits away
            base = drop_fields(base, clashing)
        return with_fields(base, fields)

    def _unoccluded(
        self, u: np.ndarray, v: np.ndarray, depth: np.ndarray, camera: PinholeCamera
    ) -> np.ndarray:
        """Visibility of in-image points against a splatted per-cell minimum depth."""
        cfg = self.config
        width, height = camera.image_size
        cell = cfg.zbuffer_cell_px
        grid_w, grid_h = -(-width // cell), -(-height // cell)
        col = np.clip(np.rint(u).astype(np.intp), 0, width - 1) // cell
        row = np.clip(np.rint(v).astype(np.intp), 0, height - 1) // cell
        cell_index = row * grid_w + col
        depth32 = depth.astype(np.float32)
        zbuffer = np.full(grid_h * grid_w, np.inf, dtype=np.float32)
        np.minimum.at(zbuffer, cell_index, depth32)

        occupied = np.flatnonzero(np.isfinite(zbuffer))
        focal = self._focal_px(camera)
        radius_px = focal * cfg.splat_radius_m / zbuffer[occupied].astype(np.float64)
        radius_px = np.clip(radius_px, cfg.min_splat_px, cfg.max_splat_px)
        radius_cells = np.ceil(radius_px / cell - 1e-9).astype(np.intp)  # half-width beyond the own cell

        local_min = np.full(grid_h * grid_w, np.inf, dtype=np.float32)
        for radius in np.flatnonzero(np.bincount(radius_cells)):  # the few distinct half-widths
            members = occupied[radius_cells == radius]
            layer = np.full(grid_h * grid_w, np.inf, dtype=np.float32)
            layer[members] = zbuffer[members]
            if radius > 0:
                kernel = np.ones((2 * radius + 1, 2 * radius + 1), dtype=np.uint8)
                layer = cv2.erode(
                    layer.reshape(grid_h, grid_w), kernel,
                    borderType=cv2.BORDER_CONSTANT, borderValue=math.inf,
                ).reshape(-1)
            np.minimum(local_min, layer, out=local_min)

        limit = local_min[cell_index] * np.float32(1.0 + cfg.depth_tolerance_rel) + np.float32(
            cfg.depth_tolerance_abs
        )
        return depth32 <= limit

    def _focal_px(self, camera: PinholeCamera) -> float:
        matrix = camera.P_image if self.config.rectified else camera.K_image
        return 0.5 * (float(matrix[0, 0]) + float(matrix[1, 1]))
