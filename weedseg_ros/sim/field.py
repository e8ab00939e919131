"""The simulated field: a fine 2.5-D heightmap with per-cell class, instance, albedo and lidar reflectivity.

Field frame: x along the crop rows (the robot drives +x), y to the left, z up; z = 0 is the field datum, the
level mean soil plane ("the terrain is globally planar", paper 000).  Cell (iy, ix) covers
``[x0 + ix*cell, x0 + (ix+1)*cell) x [y0 + iy*cell, ...)``; heights are piecewise constant per cell
(columns), which makes class labels of ray hits unambiguous.

Content (all drawn from ``numpy.random.default_rng([seed, ...])``):
* soil: fractal roughness, furrows between ridged rows, compacted wheel lanes, clods, wet (dark) patches,
  potholes on the left wheel lane, stones (class SOIL with their own instance id);
* crop: boxwood spheres (leafy, blotchy) or sugar-beet rosettes (small and large) in rows, some missing;
* weeds: grasses (tufts of elongated blades, striped) and broad-leaf rosettes, seedling to large, between and
  inside the rows, some touching the crop;
* withered foliage flat on the ground (class UNKNOWN).
Colours (linear albedo) and 905 nm reflectivities overlap between classes on purpose.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import cv2
import numpy as np

from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN, WEED
from weedseg_ros.errors import ConfigError
from weedseg_ros.sim.config import FieldConfig
from weedseg_ros.sim.noise import fractal_noise, value_noise

__all__ = ["Field", "INSTANCE_DTYPE", "generate_field", "KIND_CODES"]

# Kinds of instances (the instance table says what each gt_instance id is).
KIND_CODES = {"boxwood": 1, "sugarbeet": 2, "grass": 3, "broadleaf": 4, "withered": 5, "stone": 6}

INSTANCE_DTYPE = np.dtype(
    [("id", np.uint16), ("label", np.uint8), ("kind", np.uint8), ("x", np.float64), ("y", np.float64),
     ("radius", np.float64), ("top", np.float64), ("center_z", np.float64)]
)

_MAX_INSTANCES = 65535


@dataclasses.dataclass
class Field:
    """Heightmap layers of a generated field plus the table of instances (plants, weeds, stones...)."""

    config: FieldConfig
    x0: float
    y0: float
    cell: float
    ground: np.ndarray  # (ny, nx) float32: bare soil incl. stones (what the wheels touch)
    height: np.ndarray  # (ny, nx) float32: visible surface (soil, stones, foliage, plants)
    label: np.ndarray  # (ny, nx) uint8 class codes
    instance: np.ndarray  # (ny, nx) uint16, 0 for plain soil
    albedo: np.ndarray  # (ny, nx, 3) float32 linear RGB reflectance, texture baked in
    reflectivity: np.ndarray  # (ny, nx) float32 905 nm reflectivity in [0, 1]
    instances: np.ndarray  # structured INSTANCE_DTYPE
    row_y: np.ndarray  # y of every crop row
    lanes_y: tuple[float, float]  # y of the right and left wheel lanes
    potholes: np.ndarray  # (k, 3) x, y, radius
    _normals: np.ndarray | None = None
    _ambient: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.height.shape  # type: ignore[return-value]

    @property
    def x_end(self) -> float:
        return self.x0 + self.shape[1] * self.cell

    @property
    def y_end(self) -> float:
        return self.y0 + self.shape[0] * self.cell

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(iy, ix, inside) of the cells containing points (x, y); indices clipped into the grid."""
        fx = (np.asarray(x) - self.x0) / self.cell
        fy = (np.asarray(y) - self.y0) / self.cell
        ny, nx = self.shape
        inside = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
        ix = np.clip(np.floor(np.nan_to_num(fx)), 0, nx - 1).astype(np.intp)
        iy = np.clip(np.floor(np.nan_to_num(fy)), 0, ny - 1).astype(np.intp)
        return iy, ix, inside

    def sample_ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear bare-soil height at (x, y) (edge values outside the grid), float64."""
        fx = np.clip((np.asarray(x, dtype=np.float64) - self.x0) / self.cell - 0.5, 0, self.shape[1] - 1.001)
        fy = np.clip((np.asarray(y, dtype=np.float64) - self.y0) / self.cell - 0.5, 0, self.shape[0] - 1.001)
        ix, iy = np.floor(fx).astype(np.intp), np.floor(fy).astype(np.intp)
        ax, ay = fx - ix, fy - iy
        g = self.ground
        return ((g[iy, ix] * (1 - ax) + g[iy, ix + 1] * ax) * (1 - ay)
                + (g[iy + 1, ix] * (1 - ax) + g[iy + 1, ix + 1] * ax) * ay)

    @property
    def normals(self) -> np.ndarray:
        """(ny, nx, 3) float32 unit surface normals from the lightly smoothed surface (for shading)."""
        if self._normals is None:
            smooth = cv2.GaussianBlur(self.height, (0, 0), 1.0)
            gy, gx = np.gradient(smooth, self.cell)
            n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
            self._normals = n.astype(np.float32)
        return self._normals

    @property
    def ambient(self) -> np.ndarray:
        """(ny, nx) float32 sky visibility in (0, 1]: cells lower than their surroundings get less sky light."""
        if self._ambient is None:
            around = cv2.GaussianBlur(self.height, (0, 0), 0.06 / self.cell)
            self._ambient = np.exp(-np.maximum(around - self.height, 0.0) * 9.0).astype(np.float32)
        return self._ambient

    def local_ground_plane(self, x: float, y: float, radius: float = 1.0) -> tuple[float, float, float]:
        """Least-squares plane ``z = a + b*(X - x) + c*(Y - y)`` of the bare soil within ``radius``: (a, b, c)."""
        iy, ix, _ = self.cell_index(np.array([x - radius, x + radius]), np.array([y - radius, y + radius]))
        sub = self.ground[iy[0]: iy[1] + 1: 4, ix[0]: ix[1] + 1: 4]
        ys = self.y0 + (np.arange(iy[0], iy[1] + 1, 4) + 0.5) * self.cell - y
        xs = self.x0 + (np.arange(ix[0], ix[1] + 1, 4) + 0.5) * self.cell - x
        X, Y = np.meshgrid(xs, ys)
        keep = X * X + Y * Y <= radius * radius
        A = np.stack([np.ones(keep.sum()), X[keep], Y[keep]], axis=1)
        coef, *_ = np.linalg.lstsq(A, sub[keep].astype(np.float64), rcond=None)
        return float(coef[0]), float(coef[1]), float(coef[2])


# ----------------------------------------------------------------------------------------------- materials
# Linear RGB albedo means and reflectivity (mean, std).  Chosen to overlap: young boxwood shoots are as light
# as grass, some broad-leaf weeds as dark as boxwood, wet soil as dark as shaded foliage, withered leaves are
# soil-brown but brighter.
_ALBEDO = {
    "soil": (0.165, 0.122, 0.086),
    "boxwood": (0.052, 0.105, 0.036),
    "boxwood_shoot": (0.10, 0.175, 0.055),
    "sugarbeet": (0.068, 0.15, 0.05),
    "grass": (0.095, 0.17, 0.052),
    "broadleaf": (0.07, 0.145, 0.046),
    "withered": (0.20, 0.145, 0.065),
    "stone": (0.21, 0.2, 0.18),
}
_REFLECT = {
    "soil": (0.28, 0.04),
    "boxwood": (0.46, 0.06),
    "sugarbeet": (0.55, 0.06),
    "grass": (0.5, 0.07),
    "broadleaf": (0.53, 0.07),
    "withered": (0.42, 0.07),
    "stone": (0.31, 0.05),
}


def _instance_colour(kind: str, rng: np.random.Generator, brightness_std: float = 0.18) -> np.ndarray:
    """Per-instance albedo: the material mean with brightness and hue variation."""
    base = np.array(_ALBEDO[kind], dtype=np.float32)
    return (base * np.exp(rng.normal(0.0, brightness_std)) * np.exp(rng.normal(0.0, 0.07, 3))).astype(np.float32)


class _Builder:
    """Mutable state while painting objects into the heightmap layers (max-height composition)."""

    def __init__(self, config: FieldConfig) -> None:
        self.config = config
        self.cell = config.cell
        self.nx = int(round(config.length / config.cell))
        self.ny = int(round(config.width / config.cell))
        if self.nx * self.ny > 15_000_000:
            raise ConfigError(f"field of {self.nx}x{self.ny} cells is too large (reduce length/width or grow cell)")
        self.x0 = config.x_start
        self.y0 = -config.width / 2.0
        self.rng = np.random.default_rng([config.seed, 0x5EED])
        self.day_rng = np.random.default_rng([config.seed, config.day, 0xDA7])
        shape = (self.ny, self.nx)
        self.height = np.zeros(shape, np.float32)
        self.label = np.full(shape, SOIL, np.uint8)
        self.instance = np.zeros(shape, np.uint16)
        self.albedo = np.zeros(shape + (3,), np.float32)
        self.reflect = np.zeros(shape, np.float32)
        self.instances: list[tuple] = []
        self.potholes = np.zeros((0, 3))
        # Shared texture noise (indexing windows of these is much cheaper than per-object noise).
        self.leaf_noise = fractal_noise(shape, (2.0, 1.0), (1.0, 0.6), self.rng)
        self.cluster_noise = value_noise(shape, 0.035 / self.cell, self.rng)

    # --- geometry helpers
    def window(self, x: float, y: float, radius: float) -> tuple[slice, slice, np.ndarray, np.ndarray] | None:
        """Slices of the cells within ``radius`` of (x, y) plus their centre coordinates (X (1,w), Y (h,1))."""
        ix0 = max(int(math.floor((x - radius - self.x0) / self.cell)), 0)
        ix1 = min(int(math.ceil((x + radius - self.x0) / self.cell)) + 1, self.nx)
        iy0 = max(int(math.floor((y - radius - self.y0) / self.cell)), 0)
        iy1 = min(int(math.ceil((y + radius - self.y0) / self.cell)) + 1, self.ny)
        if ix1 <= ix0 or iy1 <= iy0:
            return None
        X = (self.x0 + (np.arange(ix0, ix1) + 0.5) * self.cell).astype(np.float32)[None, :]
        Y = (self.y0 + (np.arange(iy0, iy1) + 0.5) * self.cell).astype(np.float32)[:, None]
        return slice(iy0, iy1), slice(ix0, ix1), X, Y

    def new_instance(self, label: int, kind: str, x: float, y: float, radius: float, top: float,
                     center_z: float = float("nan")) -> int:
        ident = len(self.instances) + 1
        if ident > _MAX_INSTANCES:
            raise ConfigError("too many instances for a UINT16 gt_instance; lower the densities")
        self.instances.append((ident, label, KIND_CODES[kind], x, y, radius, top, center_z))
        return ident

    def paint(self, ys: slice, xs: slice, h: np.ndarray, label: int, ident: int, albedo: np.ndarray,
              reflect: np.ndarray | float) -> np.ndarray:
        """Write the object's cells where its height ``h`` (NaN = absent) rises above the current surface."""
        current = self.height[ys, xs]
        mask = np.isfinite(h) & (h > current)
        if not mask.any():
            return mask
        current[mask] = h[mask]
        self.label[ys, xs][mask] = label
        self.instance[ys, xs][mask] = ident
        alb = np.broadcast_to(albedo, h.shape + (3,))
        self.albedo[ys, xs][mask] = alb[mask]
        self.reflect[ys, xs][mask] = np.broadcast_to(np.float32(reflect) if np.isscalar(reflect) else reflect, h.shape)[mask]
        return mask

    def soil_reflect_noise(self, ys: slice, xs: slice, kind: str, shape: tuple[int, int]) -> np.ndarray:
        mean, std = _REFLECT[kind]
        per = self.rng.normal(mean, std * 0.6)
        return np.clip(per + std * 0.8 * self.leaf_noise[ys, xs][: shape[0], : shape[1]], 0.02, 0.95).astype(np.float32)


def _build_soil(b: _Builder) -> np.ndarray:
    """Soil height, albedo and reflectivity everywhere; returns the wet-fraction map."""
    c = b.config
    shape = (b.ny, b.nx)
    rough = fractal_noise(shape, (0.6 / b.cell, 0.15 / b.cell, 0.04 / b.cell, 0.012 / b.cell), (1.0, 0.7, 0.45, 0.3), b.rng)
    Y = (b.y0 + (np.arange(b.ny) + 0.5) * b.cell).astype(np.float32)[:, None]
    X = (b.x0 + (np.arange(b.nx) + 0.5) * b.cell).astype(np.float32)[None, :]
    ridges = np.float32(c.furrow_depth * 0.5) * np.cos(np.float32(2 * np.pi / c.row_spacing) * Y)
    height = rough * np.float32(c.soil_roughness) + ridges
    # Compacted wheel lanes: smoother and a little lower, with a faint tread pattern.
    lane_w = 0.16
    lane = np.zeros((b.ny, 1), np.float32)
    for ly in (-c.wheel_track / 2, c.wheel_track / 2):
        lane = np.maximum(lane, np.clip(1.0 - np.abs(Y - ly) / lane_w, 0.0, 1.0))
    tread = np.float32(0.002) * (np.cos(np.float32(2 * np.pi / 0.04) * X) > 0.6)
    height = height * (1.0 - 0.6 * lane) + lane * (np.float32(-0.012) + tread)
    # Clods: small ellipsoidal lumps of soil.
    n_clods = b.rng.poisson(c.clod_density * c.length * c.width)
    for cx, cy, radius, rel in zip(b.rng.uniform(b.x0, b.x0 + c.length, n_clods), b.rng.uniform(b.y0, -b.y0, n_clods),
                                   b.rng.uniform(0.008, 0.035, n_clods), b.rng.uniform(0.4, 0.8, n_clods)):
        win = b.window(cx, cy, radius)
        if win is None:
            continue
        ys, xs, WX, WY = win
        d2 = ((WX - cx) ** 2 + (WY - cy) ** 2) / radius**2
        bump = np.where(d2 < 1, radius * rel * np.sqrt(np.maximum(1 - d2, 0)), 0).astype(np.float32)
        height[ys, xs] = np.maximum(height[ys, xs], height[ys, xs] + bump * 0.8)
    # Potholes on the left wheel lane (where the robot's left wheels run), bowl-shaped and wet.
    potholes = []
    x = c.pothole_x
    for _ in range(c.pothole_count):
        px = x + b.rng.uniform(-0.1, 0.1)
        py = c.wheel_track / 2 + b.rng.uniform(-0.03, 0.03)
        radius = c.pothole_diameter / 2
        potholes.append((px, py, radius))
        win = b.window(px, py, radius * 1.3)
        if win is not None:
            ys, xs, WX, WY = win
            d2 = (((WX - px) / radius) ** 2 + ((WY - py) / (radius * 0.85)) ** 2).astype(np.float32)
            dip = np.where(d2 < 1, c.pothole_depth * np.maximum(1 - d2, 0) ** 0.7, 0).astype(np.float32)
            rim = np.where((d2 >= 1) & (d2 < 1.69), 0.015 * np.sin(np.pi * (np.sqrt(d2) - 1) / 0.3), 0).astype(np.float32)
            height[ys, xs] += rim - dip
        x += max(2.5, c.pothole_diameter * 3) + b.rng.uniform(0, 2.0)
    b.height[:] = height
    # Moisture: low-frequency patches (per seed and day), furrow bottoms and potholes wetter.
    moist_noise = value_noise(shape, 0.5 / b.cell, b.day_rng) + 0.5 * value_noise(shape, 0.1 / b.cell, b.day_rng)
    threshold = float(np.quantile(moist_noise, 1.0 - c.soil_moisture)) if c.soil_moisture > 0 else np.inf
    wet = np.clip((moist_noise - threshold) * 2.0 + 0.5, 0.0, 1.0) if np.isfinite(threshold) else np.zeros(shape, np.float32)
    wet = np.maximum(wet, np.clip(-height / 0.04, 0, 1)).astype(np.float32)
    texture = np.exp(0.22 * fractal_noise(shape, (0.02 / b.cell, 4.0, 1.5), (1.0, 0.8, 0.5), b.rng)).astype(np.float32)
    clod_shade = 1.0 + 6.0 * np.clip(height - cv2.GaussianBlur(height, (0, 0), 3.0), -0.03, 0.03)
    brightness = (1.0 - 0.5 * wet) * texture * clod_shade
    b.albedo[:] = np.asarray(_ALBEDO["soil"], np.float32)[None, None, :] * brightness[..., None]
    mean, std = _REFLECT["soil"]
    b.reflect[:] = np.clip(mean * (1.0 - 0.45 * wet) + std * b.leaf_noise, 0.03, 0.9)
    b.potholes = np.array(potholes, dtype=np.float64).reshape(-1, 3)
    return wet


def _build_stones(b: _Builder) -> None:
    c = b.config
    n = b.rng.poisson(c.stone_density * c.length * c.width)
    for sx, sy, radius in zip(b.rng.uniform(b.x0, b.x0 + c.length, n), b.rng.uniform(b.y0, -b.y0, n),
                              b.rng.lognormal(np.log(0.03), 0.45, n)):
        radius = float(np.clip(radius, 0.012, 0.1))
        aspect = b.rng.uniform(0.6, 1.0)
        angle = b.rng.uniform(0, np.pi)
        rel = b.rng.uniform(0.35, 0.7)
        win = b.window(sx, sy, radius)
        if win is None:
            continue
        ys, xs, WX, WY = win
        ground = b.height[ys, xs]
        base = float(np.median(ground))
        u = (WX - sx) * math.cos(angle) + (WY - sy) * math.sin(angle)
        v = -(WX - sx) * math.sin(angle) + (WY - sy) * math.cos(angle)
        d2 = (u / radius) ** 2 + (v / (radius * aspect)) ** 2
        top = radius * rel
        h = np.where(d2 < 1, base + top * np.sqrt(np.maximum(1 - d2, 0)) - 0.3 * top, np.nan).astype(np.float32)
        ident = b.new_instance(SOIL, "stone", sx, sy, radius, base + 0.7 * top)
        colour = _instance_colour("stone", b.rng, 0.25)
        tex = np.exp(0.15 * b.leaf_noise[ys, xs])[..., None]
        b.paint(ys, xs, h, SOIL, ident, colour * tex, b.soil_reflect_noise(ys, xs, "stone", h.shape))


def _build_withered(b: _Builder) -> None:
    c = b.config
    n = b.rng.poisson(c.withered_density * c.length * c.width)
    for wx, wy in zip(b.rng.uniform(b.x0, b.x0 + c.length, n), b.rng.uniform(b.y0, -b.y0, n)):
        n_leaves = int(b.rng.integers(1, 6))
        spread = b.rng.uniform(0.0, 0.05)
        ident = b.new_instance(UNKNOWN, "withered", wx, wy, spread + 0.05, 0.0)
        colour = _instance_colour("withered", b.rng, 0.25)
        top = -np.inf
        for _ in range(n_leaves):
            lx, ly = wx + b.rng.normal(0, spread + 1e-3), wy + b.rng.normal(0, spread + 1e-3)
            length = b.rng.uniform(0.015, 0.05)
            width = length * b.rng.uniform(0.35, 0.7)
            angle = b.rng.uniform(0, np.pi)
            win = b.window(lx, ly, length)
            if win is None:
                continue
            ys, xs, WX, WY = win
            u = (WX - lx) * math.cos(angle) + (WY - ly) * math.sin(angle)
            v = -(WX - lx) * math.sin(angle) + (WY - ly) * math.cos(angle)
            d2 = (u / length) ** 2 + (v / width) ** 2
            curl = b.rng.uniform(0.002, 0.008)
            h = np.where(d2 < 1, b.height[ys, xs] + 0.002 + curl * d2, np.nan).astype(np.float32)
            tex = (np.exp(0.2 * b.leaf_noise[ys, xs]) * (1 - 0.25 * np.exp(-(v / (0.12 * width)) ** 2)))[..., None]
            b.paint(ys, xs, h, UNKNOWN, ident, colour * tex, b.soil_reflect_noise(ys, xs, "withered", h.shape))
            if np.isfinite(h).any():
                top = max(top, float(np.nanmax(h)))
        b.instances[ident - 1] = b.instances[ident - 1][:6] + (top if np.isfinite(top) else 0.0, float("nan"))


def _row_positions(b: _Builder) -> np.ndarray:
    c = b.config
    half = c.width / 2 - 0.1
    k = np.arange(-int(half // c.row_spacing), int(half // c.row_spacing) + 1)
    rows = k * c.row_spacing
    lanes = np.array([-c.wheel_track / 2, c.wheel_track / 2])
    keep = np.min(np.abs(rows[:, None] - lanes[None, :]), axis=1) > 0.15
    return rows[keep]


def _plant_sites(b: _Builder, rows: np.ndarray, *, start: float, end: float) -> Iterator[tuple[float, float]]:
    """(x, y) of every crop plant along the rows: nominal spacing with a random phase per row (from ``start``
    to ``end`` metres short of the field's ends), some plants missing, each position jittered."""
    c = b.config
    for row in rows:
        xs_nominal = np.arange(b.x0 + start, b.x0 + c.length - end, c.plant_spacing) + b.rng.uniform(0, c.plant_spacing)
        for px in xs_nominal:
            if b.rng.random() < c.missing_plant_probability:
                continue
            px += b.rng.normal(0, c.plant_jitter)
            yield px, row + b.rng.normal(0, c.plant_jitter)


def _build_boxwood(b: _Builder, rows: np.ndarray) -> list[tuple[float, float, float]]:
    """Spherical boxwood plants; returns (x, y, radius) of each for placing touching weeds."""
    c = b.config
    plants = []
    for px, py in _plant_sites(b, rows, start=0.4, end=0.3):
        radius = float(np.clip(b.rng.normal(c.plant_size, c.plant_size_spread), 0.5 * c.plant_size, 1.5 * c.plant_size)) / 2
        win = b.window(px, py, radius * 1.12)
        if win is None:
            continue
        ys, xs, WX, WY = win
        base = float(b.height[ys, xs].mean())
        # A clipped ball seen from above: a full dome from the ground up (no overhang in 2.5-D), its
        # flanks steep near the ground as a sphere's are.
        top_height = radius * b.rng.uniform(1.6, 1.8)
        zc = base + top_height - radius  # centre of the equivalent sphere
        d2 = (WX - px) ** 2 + (WY - py) ** 2
        cluster = b.cluster_noise[ys, xs]
        leaf = b.leaf_noise[ys, xs]
        r_eff = radius * (1.0 + 0.04 * np.clip(cluster, -2.5, 2.5))  # at most 1.1 x radius
        inside = d2 < r_eff**2
        cap = base + top_height * np.maximum(1.0 - d2 / r_eff**2, 0.0) ** 0.42
        # Leaf clusters make the surface bumpy; small gaps let rays into the canopy.
        cap = cap + 0.012 * cluster + 0.004 * leaf - np.where(cluster < -1.7, 0.04, 0.0)
        h = np.where(inside, cap, np.nan).astype(np.float32)
        ident = b.new_instance(CROP, "boxwood", px, py, radius, float(np.nanmax(h)) if inside.any() else zc + radius, zc)
        colour = _instance_colour("boxwood", b.rng, 0.15)
        shoot = np.asarray(_ALBEDO["boxwood_shoot"], np.float32) * np.float32(np.exp(b.rng.normal(0, 0.1)))
        shoot_amount = np.clip((cluster - 1.0) * 1.5, 0, 1) * np.clip((cap - zc) / radius * 2, 0, 1)
        # Inner, shaded leaves near the ground are darker.
        colour_scale = (0.6 + 0.4 * np.clip((cap - base) / top_height * 1.5, 0, 1))[..., None]
        tex = np.exp(0.3 * leaf)[..., None]
        mix = shoot_amount[..., None]
        alb = (colour[None, None, :] * (1 - mix) + shoot[None, None, :] * mix) * tex * colour_scale
        b.paint(ys, xs, h, CROP, ident, alb.astype(np.float32), b.soil_reflect_noise(ys, xs, "boxwood", h.shape))
        plants.append((px, py, radius))
    return plants


def _paint_rosette(b: _Builder, px: float, py: float, n_leaves: int, length: float, width_ratio: float,
                   leaf_height: float, label: int, kind: str, colour: np.ndarray, ident: int,
                   rng: np.random.Generator, midrib: float = 0.25) -> float:
    """Leaves as ellipses radiating from (px, py), arched, with a lighter midrib; returns the top height."""
    win = b.window(px, py, length * 1.05)
    if win is None:
        return 0.0
    ys, xs, WX, WY = win
    base = float(b.height[ys, xs].mean())
    start = rng.uniform(0, 2 * np.pi)
    angles = start + np.arange(n_leaves) * (2 * np.pi / n_leaves) + rng.normal(0, 0.25, n_leaves)
    lengths = length * rng.uniform(0.65, 1.0, n_leaves)
    dx, dy = (WX - px)[..., None], (WY - py)[..., None]
    ca, sa = np.cos(angles).astype(np.float32), np.sin(angles).astype(np.float32)
    u = dx * ca + dy * sa  # along the leaf
    v = -dx * sa + dy * ca
    half = lengths / 2
    s = (u - half) / half  # -1 at the stem, +1 at the tip
    w = v / (half * width_ratio)
    inside = (s * s + w * w < 1) | ((u > 0) & (u < half * 0.4) & (np.abs(v) < 0.004))
    along = np.clip(u / lengths, 0, 1)
    profile = leaf_height * (np.sin(np.pi * np.clip(along, 0, 1) ** 0.7) * 0.75 + 0.25 * (1 - along))
    leaf_h = np.where(inside, base + 0.003 + profile * (1 - 0.3 * w * w) + 0.002 * np.arange(n_leaves) / n_leaves, -np.inf)
    best = np.argmax(leaf_h, axis=-1)
    h = np.take_along_axis(leaf_h, best[..., None], axis=-1)[..., 0]
    h = np.where(np.isfinite(h), h, np.nan).astype(np.float32)
    v_best = np.take_along_axis(np.abs(w), best[..., None], axis=-1)[..., 0]
    rib = np.exp(-(v_best / 0.12) ** 2)
    tex = (np.exp(0.18 * b.leaf_noise[ys, xs]) * (1 + midrib * rib))[..., None]
    refl = b.soil_reflect_noise(ys, xs, kind, h.shape)
    b.paint(ys, xs, h, label, ident, (colour[None, None, :] * tex).astype(np.float32), refl)
    return float(np.nanmax(h)) if np.isfinite(h).any() else base


def _build_sugarbeet(b: _Builder, rows: np.ndarray) -> list[tuple[float, float, float]]:
    c = b.config
    plants = []
    for px, py in _plant_sites(b, rows, start=0.2, end=0.2):
        large = b.rng.random() < c.large_plant_fraction
        spread = c.plant_size_spread / max(c.plant_size, 1e-3)
        diameter = c.plant_size * (1.0 if large else 0.35) * float(np.exp(b.rng.normal(0, spread)))
        radius = max(diameter / 2, 0.015)
        n_leaves = int(b.rng.integers(6, 12) if large else b.rng.integers(2, 6))
        leaf_height = radius * b.rng.uniform(0.5, 0.9)
        ident = b.new_instance(CROP, "sugarbeet", px, py, radius, 0.0)
        colour = _instance_colour("sugarbeet", b.rng, 0.15)
        top = _paint_rosette(b, px, py, n_leaves, radius, b.rng.uniform(0.45, 0.65), leaf_height, CROP,
                             "sugarbeet", colour, ident, b.rng, midrib=0.35)
        b.instances[ident - 1] = b.instances[ident - 1][:6] + (top, float("nan"))
        plants.append((px, py, radius))
    return plants


def _build_grass(b: _Builder, gx: float, gy: float, size: float, ident: int) -> float:
    """A tuft of elongated blades (thin raised lines with stripes along them); returns the top height."""
    rng = b.rng
    n_blades = int(np.clip(rng.poisson(3 + 10 * size / 0.15), 1, 30))
    main = rng.uniform(0, 2 * np.pi)
    spread = rng.uniform(0.4, 2.0)
    angles = main + rng.normal(0, spread, n_blades)
    lengths = size * rng.uniform(0.4, 1.0, n_blades)
    widths = np.maximum(rng.uniform(0.003, 0.008, n_blades) * (0.6 + size / 0.15), b.cell * 0.8)
    heights = lengths * rng.uniform(0.25, 0.7, n_blades)
    win = b.window(gx, gy, size * 1.02 + 0.01)
    if win is None:
        return 0.0
    ys, xs, WX, WY = win
    base = float(b.height[ys, xs].mean())
    dx, dy = (WX - gx)[..., None], (WY - gy)[..., None]
    ca, sa = np.cos(angles).astype(np.float32), np.sin(angles).astype(np.float32)
    u = dx * ca + dy * sa
    v = -dx * sa + dy * ca
    along = u / lengths
    taper = widths / 2 * (1 - 0.7 * np.clip(along, 0, 1)) + b.cell * 0.5
    inside = (along >= 0) & (along <= 1) & (np.abs(v) <= taper)
    profile = heights * np.sin(np.pi * np.clip(along, 0, 1) * 0.85) ** 0.8 + 0.004
    blade_h = np.where(inside, base + profile + 0.001 * np.arange(n_blades) / n_blades, -np.inf)
    best = np.argmax(blade_h, axis=-1)
    h = np.take_along_axis(blade_h, best[..., None], axis=-1)[..., 0]
    h = np.where(np.isfinite(h), h, np.nan).astype(np.float32)
    v_best = np.take_along_axis(v / taper, best[..., None], axis=-1)[..., 0]
    stripes = 1 + 0.22 * np.cos(np.pi * 3 * v_best)  # parallel veins along the blade
    colour = _instance_colour("grass", rng, 0.22)
    tex = (stripes * np.exp(0.08 * b.leaf_noise[ys, xs]))[..., None]
    albedo = (colour[None, None, :] * tex).astype(np.float32)
    b.paint(ys, xs, h, WEED, ident, albedo, b.soil_reflect_noise(ys, xs, "grass", h.shape))
    return float(np.nanmax(h)) if np.isfinite(h).any() else base


def _build_weeds(b: _Builder, crop: list[tuple[float, float, float]]) -> None:
    c = b.config
    n = b.rng.poisson(c.weed_density * c.length * c.width)
    for _ in range(n):
        # Seedling (2 cm) to large (25 cm): log-normal sizes.
        size = float(np.clip(b.rng.lognormal(np.log(0.06), 0.6), 0.015, 0.28))
        if crop and b.rng.random() < c.weed_near_crop_fraction:
            cx, cy, cr = crop[int(b.rng.integers(len(crop)))]
            angle = b.rng.uniform(0, 2 * np.pi)
            dist = cr + b.rng.uniform(-0.03, 0.05)
            wx, wy = cx + dist * math.cos(angle), cy + dist * math.sin(angle)
        else:
            wx, wy = b.rng.uniform(b.x0, b.x0 + c.length), b.rng.uniform(b.y0, -b.y0)
        grass = b.rng.random() < c.grass_fraction
        if grass:
            ident = b.new_instance(WEED, "grass", wx, wy, size, 0.0)
            top = _build_grass(b, wx, wy, size, ident)
        else:
            ident = b.new_instance(WEED, "broadleaf", wx, wy, size / 2, 0.0)
            colour = _instance_colour("broadleaf", b.rng, 0.25)
            top = _paint_rosette(b, wx, wy, int(b.rng.integers(2, 9)), size / 2, b.rng.uniform(0.55, 0.9),
                                 size / 2 * b.rng.uniform(0.2, 0.6), WEED, "broadleaf", colour, ident, b.rng,
                                 midrib=0.2)
        b.instances[ident - 1] = b.instances[ident - 1][:6] + (top, float("nan"))


def generate_field(config: FieldConfig) -> Field:
    """Build the field for ``config`` (deterministic from ``config.seed`` and ``config.day``)."""
    if not isinstance(config, FieldConfig):
        raise ConfigError(f"generate_field needs a FieldConfig, got {type(config).__name__}")
    b = _Builder(config)
    _build_soil(b)
    _build_stones(b)
    ground = b.height.copy()
    _build_withered(b)
    rows = _row_positions(b)
    crop = _build_boxwood(b, rows) if config.preset == "boxwood" else _build_sugarbeet(b, rows)
    _build_weeds(b, crop)
    instances = np.array(b.instances, dtype=INSTANCE_DTYPE) if b.instances else np.zeros(0, INSTANCE_DTYPE)
    albedo = np.clip(b.albedo, 0.0, 1.0)
    return Field(
        config=config, x0=b.x0, y0=b.y0, cell=b.cell, ground=ground, height=b.height, label=b.label,
        instance=b.instance, albedo=albedo, reflectivity=b.reflect, instances=instances, row_y=rows,
        lanes_y=(-config.wheel_track / 2, config.wheel_track / 2), potholes=b.potholes,
    )

