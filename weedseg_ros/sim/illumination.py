"""Per-day daylight: sun direction and strength, sky light, colour temperature, clouds, camera exposure.

A "day" is an integer; everything here is drawn from ``default_rng([day, ...])`` so the same day always
looks the same and different days look different (paper 000: training and test data from different days
"and thus under different illumination conditions").
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from weedseg_ros.sim.field import Field

__all__ = ["Illumination", "daylight", "colour_temperature_rgb", "sun_visibility"]

# Approximate sRGB-linear white point of a black body (normalised to max 1), for a few temperatures [K].
_CCT_TABLE = np.array([
    [3000, 1.00, 0.71, 0.42],
    [4000, 1.00, 0.82, 0.64],
    [5000, 1.00, 0.89, 0.81],
    [6000, 1.00, 0.96, 0.94],
    [6500, 1.00, 1.00, 1.00],
    [7500, 0.90, 0.95, 1.00],
    [9000, 0.82, 0.89, 1.00],
])
_CAMERA_WHITE_BALANCE_K = 5500.0


def colour_temperature_rgb(kelvin: float) -> np.ndarray:
    """Relative linear RGB of daylight at a correlated colour temperature (interpolated table)."""
    return np.array([np.interp(kelvin, _CCT_TABLE[:, 0], _CCT_TABLE[:, i]) for i in (1, 2, 3)], dtype=np.float32)


@dataclasses.dataclass(frozen=True)
class Illumination:
    """Daylight of one day, in the field frame."""

    day: int
    sun_elevation: float  # rad
    sun_azimuth: float  # rad, counter-clockwise from +x
    cloud_cover: float  # 0 clear .. 1 overcast
    sun_rgb: np.ndarray  # (3,) linear irradiance of direct sun
    sky_rgb: np.ndarray  # (3,) linear irradiance of the sky
    exposure: float  # scale from radiance to the camera's linear 0..1 range
    wind: tuple[float, float]  # cloud-shadow drift [m/s]
    cloud_noise: np.ndarray  # coarse noise lattice for moving cloud shadows (2 m spacing)
    cloud_phase: float

    @property
    def sun_direction(self) -> np.ndarray:
        """Unit vector from the ground towards the sun (field frame)."""
        ce = math.cos(self.sun_elevation)
        return np.array([ce * math.cos(self.sun_azimuth), ce * math.sin(self.sun_azimuth), math.sin(self.sun_elevation)])

    def sun_fraction(self, x: np.ndarray, y: np.ndarray, t: float) -> np.ndarray:
        """Fraction of direct sun not blocked by drifting clouds at field points (x, y) and time t [s]."""
        depth = 4.0 * self.cloud_cover * (1.0 - self.cloud_cover)  # partial cover -> strongest variation
        if depth <= 1e-6:
            return np.ones_like(np.asarray(x, dtype=np.float32))
        gx = ((np.asarray(x) - self.wind[0] * t) / 2.0 + self.cloud_phase) % (self.cloud_noise.shape[1] - 1)
        gy = ((np.asarray(y) - self.wind[1] * t) / 2.0 + self.cloud_phase) % (self.cloud_noise.shape[0] - 1)
        ix, iy = np.floor(gx).astype(np.intp), np.floor(gy).astype(np.intp)
        ax, ay = gx - ix, gy - iy
        sx, sy = ax * ax * (3 - 2 * ax), ay * ay * (3 - 2 * ay)
        n = self.cloud_noise
        value = ((n[iy, ix] * (1 - sx) + n[iy, ix + 1] * sx) * (1 - sy)
                 + (n[iy + 1, ix] * (1 - sx) + n[iy + 1, ix + 1] * sx) * sy)
        blocked = 1.0 / (1.0 + np.exp(-3.0 * (value - (1.0 - 2.0 * self.cloud_cover))))
        return (1.0 - 0.85 * depth * blocked).astype(np.float32)


def daylight(day: int) -> Illumination:
    """The illumination of ``day`` (deterministic)."""
    rng = np.random.default_rng([int(day), 0x5A1])
    cloud = float(rng.beta(0.8, 0.9))
    elevation = math.radians(rng.uniform(22.0, 62.0))
    azimuth = rng.uniform(0.0, 2 * math.pi)
    kelvin = rng.uniform(4800.0, 5800.0) + 1800.0 * cloud
    white = colour_temperature_rgb(_CAMERA_WHITE_BALANCE_K)
    tint = colour_temperature_rgb(kelvin) / white
    sun_strength = (1.0 - 0.85 * cloud) * rng.uniform(0.85, 1.1)
    sky_strength = 0.12 + 0.45 * cloud
    sky_tint = colour_temperature_rgb(kelvin + 2500.0 * (1.0 - cloud)) / white  # a clear sky is bluish
    sun_rgb = (tint * sun_strength).astype(np.float32)
    sky_rgb = (sky_tint * sky_strength).astype(np.float32)
    # Auto exposure set once per day: soil (albedo ~0.14) lit at the day's typical level -> ~0.2 linear.
    typical = sun_strength * math.sin(elevation) + sky_strength
    exposure = 0.2 / (0.14 * typical) * float(np.exp(rng.normal(0.0, 0.18)))
    wind_speed, wind_dir = rng.uniform(0.5, 4.0), rng.uniform(0, 2 * math.pi)
    return Illumination(
        day=int(day), sun_elevation=elevation, sun_azimuth=azimuth, cloud_cover=cloud, sun_rgb=sun_rgb,
        sky_rgb=sky_rgb, exposure=exposure, wind=(wind_speed * math.cos(wind_dir), wind_speed * math.sin(wind_dir)),
        cloud_noise=rng.standard_normal((64, 64)).astype(np.float32), cloud_phase=float(rng.uniform(0, 30)),
    )


def sun_visibility(field: Field, light: Illumination, *, max_length: float = 2.0) -> np.ndarray:
    """(ny, nx) float32 in [0, 1]: 1 where a cell sees the sun, soft-edged cast shadows of plants elsewhere.

    Horizon test on a half-resolution heightmap: a cell is shadowed when some cell towards the sun is higher
    than the sun ray through it.  Computed once per field and day.
    """
    small = cv2.resize(field.height, (field.shape[1] // 2, field.shape[0] // 2), interpolation=cv2.INTER_AREA)
    cell = field.cell * 2
    tan_e = math.tan(light.sun_elevation)
    ux, uy = math.cos(light.sun_azimuth), math.sin(light.sun_azimuth)
    relief = float(small.max() - small.min())
    steps = int(min(max_length, relief / max(tan_e, 1e-3)) / cell)
    shadow = np.zeros(small.shape, bool)
    ny, nx = small.shape
    last = None
    for k in range(1, steps + 1):
        dx, dy = int(round(k * ux)), int(round(k * uy))
        if (dx, dy) == last:
            continue
        last = (dx, dy)
        drop = np.float32(math.hypot(dx, dy) * cell * tan_e)
        src_y0, src_y1 = max(dy, 0), ny + min(dy, 0)
        src_x0, src_x1 = max(dx, 0), nx + min(dx, 0)
        if src_y1 <= src_y0 or src_x1 <= src_x0:
            break
        dst = small[src_y0 - dy: src_y1 - dy, src_x0 - dx: src_x1 - dx]
        src = small[src_y0:src_y1, src_x0:src_x1]
        shadow[src_y0 - dy: src_y1 - dy, src_x0 - dx: src_x1 - dx] |= src - drop > dst + 0.004
    visible = cv2.GaussianBlur((~shadow).astype(np.float32), (0, 0), 0.8)
    return cv2.resize(visible, (field.shape[1], field.shape[0]), interpolation=cv2.INTER_LINEAR)
