"""The pose corrector: roll, pitch and height of base_link over the ground, per scan, and the levelled cloud.

The robot's odometry gives x, y and yaw only; roll, pitch and the height of ``base_link`` over the ground vary
with the terrain (paper 000, section 2.2).  Assuming the ground is a plane within the observed area, they are
measured from the lidar itself with the fits of :mod:`weedseg_ros.core.ground_fit` (frames and conventions
there):

* **3-D lidar** (``sensor='cloud3d'``): a robust plane fit on the points near the expected ground; the plane in
  ``base_link`` coordinates gives roll, pitch and z directly.
* **line-scan lidar** (``sensor='linescan'``): a robust line fit in the scan plane; the line gives two of the
  three unknowns, the height is the long-run one at which the solved pitch averages to zero.

:class:`PoseCorrector` keeps the state between scans: the last good estimate (the prefilter tracks it), the
line scan's long-run height, the IMU samples.  The lidar's mounting ``T_base_lidar`` is the configured nominal
extrinsic ``lidar_to_base = [x, y, z, roll, pitch, yaw]``.

Organized Velodyne/Ouster clouds mark "no return" with NaN: non-finite points are dropped from the fit *and*
from the levelled output, which is therefore always a flat (N,) cloud of finite points.  Optionally
(``range_smoothing_window``) each range is first smoothed along its scan line, edges kept
(:mod:`weedseg_ros.core.range_filter`).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np

from weedseg_ros.core import cloud as cloudlib
from weedseg_ros.core import range_filter
from weedseg_ros.core.clock import StreamClock
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.ground_fit import (
    MIN_HEIGHT_SLOPE,
    fit_line,
    fit_plane,
    footprint_from_base,
    height_for_zero_pitch,
    nominal_height_slope,
    normal_from_roll_pitch,
    roll_pitch_from_line,
    roll_pitch_from_normal,
)
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy, require_frame, rotation_from_rpy, rpy_from_rotation
from weedseg_ros.errors import ConfigError, MessageFormatError, PointCloudFormatError, StampError

__all__ = ["GroundConfig", "GroundEstimate", "PoseCorrector", "REASON_OK", "REASON_IMU", "REASON_FUSED", "REASON_NOMINAL"]

# Reason keys of GroundEstimate.reason (stable strings, counted in PoseCorrector.stats).
REASON_OK = "ok"
REASON_IMU = "imu"
REASON_FUSED = "fused"
REASON_NOMINAL = "nominal"


@dataclasses.dataclass(frozen=True)
class GroundConfig:
    """Parameters of the ground fit and of the pose corrector."""

    sensor: str = param("cloud3d", "lidar type: 'cloud3d' (plane fit) or 'linescan' (line in the scan plane)",
                        choices=("cloud3d", "linescan"))
    method: str = param("mlesac", "robust estimator: 'ransac' (inlier count) or 'mlesac' (mixture likelihood)",
                        choices=("ransac", "mlesac"), advanced=True)
    lidar_to_base: tuple = param((0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                                 "lidar pose in base_link: x, y, z [m], roll, pitch, yaw [rad] (the calibration)",
                                 min=-100.0, max=100.0)
    nominal_height: float = param(0.0, "nominal height of base_link over the ground when level (m)", min=-10.0,
                                  max=10.0)
    range_smoothing_window: int = param(
        0, "edge-preserving range smoothing along each scan line before the fit and the levelling: neighbours "
        "averaged on each side (0 = off; 4 for a VLP-16); see core.range_filter", min=0, max=64)
    range_smoothing_tolerance: float = param(
        0.04, "neighbours further than this (m) in range from the local surface are not averaged (keeps "
        "plant edges); about 1.5x the lidar's range noise (larger ones smooth the relief that tells small "
        "weeds)", min=0.0, max=10.0, advanced=True)
    iterations: int = param(256, "hypotheses sampled per scan (scored together, vectorised)", min=1, max=100000, advanced=True)
    max_iterations: int = param(
        2048, "when the best hypothesis so far leaves an all-ground sample less than 99 % likely (a low ground "
        "fraction), more hypotheses are drawn, 'iterations' at a time, up to this many", min=1, max=1000000, advanced=True)
    score_points: int = param(1024, "random subsample of prefiltered points used to score hypotheses", min=16,
                              max=1000000, advanced=True)
    inlier_threshold: float = param(0.05, "point-to-plane/line distance of an inlier (m); MLESAC sigma = half",
                                    min=1e-4, max=1.0, advanced=True)
    min_inliers: int = param(50, "minimum inlier count for an estimate to be accepted", min=3, max=10000000, advanced=True)
    min_inlier_fraction: float = param(0.15, "minimum inliers / prefiltered points for acceptance", min=0.0, max=1.0, advanced=True)
    max_roll: float = param(0.2, "largest plausible |roll| of base_link w.r.t. the ground (rad)", min=0.0, max=1.5)
    max_pitch: float = param(0.2, "largest plausible |pitch| of base_link w.r.t. the ground (rad)", min=0.0, max=1.5)
    height_band: float = param(0.15, "plausible |z - nominal_height| (m)", min=0.0, max=10.0)
    min_range: float = param(0.5, "points closer to the lidar are not used for the fit (m)", min=0.0, max=1000.0)
    max_range: float = param(10.0, "points farther from the lidar are not used for the fit (m)", min=0.01, max=1000.0)
    ground_window: float = param(0.3, "prefilter: |height above the expected ground| allowed at the robot (m)",
                                 min=0.01, max=10.0, advanced=True)
    tracking_slope: float = param(0.05, "prefilter widening per metre of horizontal distance while tracking the "
                                        "last good estimate (tan of an angle); the nominal prefilter uses "
                                        "max_roll/max_pitch instead", min=0.0, max=2.0, advanced=True)
    below_margin: float = param(0.1, "a point this far below the fitted ground counts as 'below ground' (m)",
                                min=0.0, max=10.0, advanced=True)
    max_below_fraction: float = param(0.05, "reject a fit with more in-range points below the ground than this "
                                            "(a plane cutting through the true ground has many)", min=0.0, max=1.0, advanced=True)
    min_inlier_spread: float = param(0.5, "3-D: minimum std of the inliers along their second principal axis (m); "
                                          "a plane cutting the true ground in a strip has little", min=0.0,
                                     max=100.0, advanced=True)
    refine: bool = param(True, "refine the best hypothesis by least squares (eigen-decomposition) on its inliers", advanced=True)
    smoothing: float = param(0.0, "exponential smoothing of roll/pitch/z: new = s*old + (1-s)*measured (0 = none)",
                             min=0.0, max=0.999)
    height_average_scans: int = param(200, "line scan: scans in the long-run average of the implied height",
                                      min=1, max=10000000, advanced=True)
    height_prior_scans: int = param(10, "line scan: weight of the nominal height in that average, in scans "
                                        "(steadies the first scans; forgotten like any scan)", min=0, max=10000000, advanced=True)
    imu_mode: str = param("none", "IMU roll/pitch: 'none', 'replace' the lidar's, or 'fuse' (weighted mean)",
                          choices=("none", "replace", "fuse"))
    imu_weight: float = param(0.5, "weight of the IMU in 'fuse' mode", min=0.0, max=1.0)
    imu_max_age: float = param(0.1, "IMU sample used only if within this time of the scan stamp (s)", min=0.0,
                               max=10.0, advanced=True)
    imu_frame: str = param("base_link", "frame_id the IMU messages carry (others are dropped as wrong_frame)")
    imu_to_base: tuple = param((0.0, 0.0, 0.0), "IMU orientation in base_link: roll, pitch, yaw (rad); the IMU's "
                               "attitude is turned into base_link's with it", min=-math.pi, max=math.pi)
    random_state: int = param(0, "seed of the hypothesis sampler", min=0, advanced=True)
    coordinate_scale: float = param(
        1.0, "the lidar's x, y, z are multiplied by this into metres (0.001 for a cloud in millimetres); integer "
        "coordinates (INT16 / INT32 fields) become float32 first, so levelled ones are never truncated",
        min=1e-9, max=1e6)

    def __post_init__(self) -> None:
        validate(self)
        if self.max_iterations < self.iterations:
            raise ConfigError(f"GroundConfig.max_iterations={self.max_iterations} is below iterations={self.iterations}")
        if len(self.lidar_to_base) != 6:
            raise ConfigError(f"GroundConfig.lidar_to_base={list(self.lidar_to_base)} must be 6 numbers "
                              "[x, y, z, roll, pitch, yaw]")
        T_base_lidar = extrinsic_from_xyzrpy(self.lidar_to_base)
        if self.sensor == "linescan":
            slope = nominal_height_slope(T_base_lidar, self.nominal_height)
            if not abs(slope) >= MIN_HEIGHT_SLOPE:
                raise ConfigError(
                    f"GroundConfig.lidar_to_base={list(self.lidar_to_base)}: at the nominal pose the ground line's "
                    f"pitch changes by only {slope:.3f} rad per metre of height (need >= {MIN_HEIGHT_SLOPE}), so the "
                    "height cannot be learnt from the line; point the scanner forward- or backward-down")
        if not self.imu_frame.strip() or self.imu_frame.startswith("/"):
            raise ConfigError(f"GroundConfig.imu_frame={self.imu_frame!r} must be a frame id without a leading '/'")
        if len(self.imu_to_base) != 3:
            raise ConfigError(f"GroundConfig.imu_to_base must be [roll, pitch, yaw], got {list(self.imu_to_base)}")
        if self.max_range <= self.min_range:
            raise ConfigError(f"GroundConfig.max_range={self.max_range} must exceed min_range={self.min_range}")


@dataclasses.dataclass(frozen=True, eq=False)
class GroundEstimate:
    """Pose of base_link w.r.t. the ground used for one scan.

    ``roll``, ``pitch`` (rad), ``z`` (m): the estimate actually applied (smoothed, or the last good / nominal one
    when this scan's measurement was rejected).  ``normal``: ground normal in base_link.  ``inlier_count`` /
    ``inlier_fraction``: of this scan's fit (0 if there was none).  ``accepted``: this scan's measurement was
    used.  ``reason``: 'ok', 'imu', 'fused', 'nominal' (no good estimate yet) or the rejection key; ``detail``:
    human-readable cause.  ``measured``: this scan's raw (roll, pitch, z), NaN where unavailable.
    """

    stamp_ns: int
    roll: float
    pitch: float
    z: float
    normal: np.ndarray
    inlier_count: int
    inlier_fraction: float
    accepted: bool
    reason: str
    T_footprint_base: np.ndarray
    T_footprint_lidar: np.ndarray
    detail: str = ""
    measured: tuple = (math.nan, math.nan, math.nan)


@dataclasses.dataclass
class _Measurement:
    roll: float = math.nan
    pitch: float = math.nan
    z: float = math.nan
    inlier_count: int = 0
    inlier_fraction: float = 0.0
    ok: bool = False
    reason: str = ""
    detail: str = ""
    # line scan only: the fitted line and its inlier points in base_link (for an IMU-given orientation)
    inlier_points_base: np.ndarray | None = None


class PoseCorrector:
    """Per-scan roll/pitch/height of base_link from the lidar, and the levelled cloud in base_footprint.

    ``process(cloud, stamp_ns)`` fits the ground, checks the result (finite; inlier count and fraction; roll,
    pitch and height within their plausible ranges; few in-range points below the fitted ground; 3-D: inliers
    spread over an area, not a strip), smooths accepted values exponentially, and otherwise keeps
    the last good estimate (before the first one: the nominal mounting, reason 'nominal').  The prefilter keeps
    points within ``[min_range, max_range]`` of the lidar and near the expected ground: relative to the last
    estimate while the previous scan was accepted (window ``ground_window`` widened by ``tracking_slope`` per
    metre), else relative to the nominal mounting (widened by the largest plausible tilt), so one bad scan can
    never lock the tracker onto a wrong plane.  ``update_imu`` supplies roll/pitch used per ``imu_mode``.
    ``stats`` counts scans, accepted ones and every reason key.
    """

    def __init__(self, config: GroundConfig) -> None:
        if not isinstance(config, GroundConfig):
            raise TypeError("PoseCorrector takes a GroundConfig")
        self.config = config
        self.T_base_lidar = extrinsic_from_xyzrpy(config.lidar_to_base)
        # Re-seeded per scan from (random_state, stamp) in process(): a scan's hypotheses do not depend on how
        # many scans came before, so a node that missed a message (or restarted) fits like the offline runner.
        self._rng = np.random.default_rng(config.random_state)
        self._nominal_slope = (nominal_height_slope(self.T_base_lidar, config.nominal_height)
                               if config.sensor == "linescan" else math.nan)
        self._imu: deque[tuple[int, float, float]] = deque(maxlen=512)
        self._imu_clock = StreamClock("IMU", repeats=True)  # drivers give a batch with one stamp
        self.stats: dict[str, int] = {}
        self.last_range_layout = "off"
        self.reset()

    def reset(self, *, clear_imu: bool = True) -> None:
        """Forget every estimate, the height average and (unless ``clear_imu`` is False) the IMU samples; keep
        stats.  After a scan clock jump the IMU buffer has already restarted on its own clock: keep it."""
        self._good: tuple[float, float, float] | None = None
        self._last_accepted = False
        self._height_weighted_sum = 0.0  # sum of k_t * h_t (exponentially forgotten after height_average_scans)
        self._height_weight = 0.0  # sum of k_t
        self._height_count = 0
        if clear_imu:
            self._imu.clear()
            self._imu_clock.reset()

    @property
    def nominal(self) -> tuple[float, float, float]:
        """(roll, pitch, z) of the nominal mounting: level, at ``nominal_height``."""
        return 0.0, 0.0, self.config.nominal_height

    @property
    def imu_samples(self) -> int:
        """IMU samples held (the newest 512 at most)."""
        return len(self._imu)

    @property
    def average_height(self) -> float:
        """Line scan: long-run height at which the solved pitch averages to zero (nominal before any scan)."""
        if self._height_count == 0 or self._height_weight == 0.0:
            return self.config.nominal_height
        return self._height_weighted_sum / self._height_weight

    def _count(self, key: str) -> None:
        self.stats[key] = self.stats.get(key, 0) + 1

    def smooth_ranges(self, cloud: np.ndarray) -> np.ndarray:
        """``cloud`` (lidar frame) after the configured range smoothing; its layout is left in
        ``last_range_layout`` (``'unordered'``: a flat 3-D cloud without ``ring``, left as it was)."""
        config = self.config
        smoothed, self.last_range_layout = range_filter.smooth_ranges(
            cloud, config.range_smoothing_window, config.range_smoothing_tolerance,
            line_scan=config.sensor == "linescan")
        return smoothed

    # -- IMU ------------------------------------------------------------------------------------------------
    def update_imu(self, stamp_ns: int, roll: float, pitch: float) -> None:
        """Store an IMU roll/pitch of base_link (rad, REP-103, already rotated into base_link by the caller).

        The IMU measures attitude w.r.t. gravity, the lidar w.r.t. the observed ground: they agree on a level
        field, so 'replace'/'fuse' suit level fields (or a trusted IMU).  The sample nearest a scan's stamp and
        within ``imu_max_age`` is used.  A clock jump either way (:mod:`weedseg_ros.core.clock`) clears the
        buffer first; a smaller step back is refused (``out_of_order``), the buffer kept (a repeated stamp, as
        drivers give a batch, is kept).
        """
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)) or stamp_ns < 0:
            raise StampError(f"IMU stamp {stamp_ns!r} must be a non-negative integer (ns)")
        if not (math.isfinite(roll) and math.isfinite(pitch)):
            raise MessageFormatError(f"IMU roll/pitch ({roll}, {pitch}) is not finite")
        if self._imu_clock.admit(stamp_ns) is not None:
            self._imu.clear()
        self._imu_clock.observe(stamp_ns)
        self._imu.append((int(stamp_ns), float(roll), float(pitch)))

    def update_imu_orientation(self, stamp_ns: int, R_ref_imu: np.ndarray, frame_id: str) -> None:
        """Store the attitude of an IMU orientation (``R_ref_imu``, gravity-aligned reference, reported in
        ``frame_id``, which must be ``imu_frame``): base_link's roll/pitch from it with the ``imu_to_base``
        mounting, then :meth:`update_imu`."""
        require_frame(frame_id, self.config.imu_frame, "IMU (imu_frame)")
        R_base_imu = rotation_from_rpy(*self.config.imu_to_base)
        roll, pitch, _ = rpy_from_rotation(np.asarray(R_ref_imu, dtype=np.float64) @ R_base_imu.T)
        self.update_imu(stamp_ns, float(roll), float(pitch))

    def _imu_at(self, stamp_ns: int) -> tuple[float, float] | None:
        if self.config.imu_mode == "none" or not self._imu:
            return None
        stamps = np.fromiter((s for s, _, _ in self._imu), dtype=np.int64, count=len(self._imu))
        distance = np.abs(stamps - stamp_ns)[::-1]  # newest first: of samples sharing a stamp, the last one wins
        nearest = len(stamps) - 1 - int(np.argmin(distance))
        if abs(int(stamps[nearest]) - stamp_ns) > self.config.imu_max_age * 1e9:
            return None
        _, roll, pitch = self._imu[nearest]
        return roll, pitch

    # -- measurement ----------------------------------------------------------------------------------------
    def _reference(self) -> tuple[tuple[float, float, float], float]:
        """Expected ground (roll, pitch, z) for the prefilter and its widening slope."""
        if self._good is not None and self._last_accepted:
            return self._good, self.config.tracking_slope
        return self.nominal, math.tan(max(self.config.max_roll, self.config.max_pitch))

    def _prefilter(self, points_lidar: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """Points (lidar frame) in range -> (those near the expected ground, outlier span, all), base_link."""
        config = self.config
        r2 = np.einsum("ij,ij->i", points_lidar, points_lidar)
        in_range = (r2 >= config.min_range ** 2) & (r2 <= config.max_range ** 2)
        points_base = cloudlib.transform_points(self.T_base_lidar, points_lidar[in_range])
        (roll, pitch, z), slope = self._reference()
        height = points_base @ normal_from_roll_pitch(roll, pitch) + z
        window = config.ground_window + slope * np.hypot(points_base[:, 0], points_base[:, 1])
        near = np.abs(height) <= window
        span = 2.0 * float(window[near].mean()) if np.any(near) else 2.0 * config.ground_window
        return points_base[near], span, points_base

    def _measure_plane(self, points_lidar: np.ndarray) -> _Measurement:
        config = self.config
        points_base, span, in_range = self._prefilter(points_lidar)
        if points_base.shape[0] < max(3, config.min_inliers):
            return _Measurement(reason="too few points", detail=f"{points_base.shape[0]} points near the ground")
        fit = fit_plane(points_base, config, self._rng, outlier_span=span)
        if fit is None:
            return _Measurement(reason="no plausible plane", detail="no hypothesis within the roll/pitch/height limits")
        roll, pitch = (float(v) for v in roll_pitch_from_normal(fit.normal))
        count = int(np.count_nonzero(fit.inliers))
        measurement = _Measurement(roll, pitch, fit.offset, count, count / points_base.shape[0])
        measurement = self._check(measurement, self._below_fraction(in_range, fit.normal, fit.offset))
        if measurement.ok and fit.spread < config.min_inlier_spread:
            measurement.ok, measurement.reason = False, "narrow support"
            measurement.detail = f"inlier spread {fit.spread:.3f} m < {config.min_inlier_spread}"
        return measurement

    def _measure_line(self, points_lidar: np.ndarray) -> _Measurement:
        config = self.config
        points_base, span, in_range = self._prefilter(points_lidar)
        if points_base.shape[0] < max(2, config.min_inliers):
            return _Measurement(reason="too few points", detail=f"{points_base.shape[0]} points near the ground")
        R, t = self.T_base_lidar[:3, :3], self.T_base_lidar[:3, 3]
        points_xy = ((points_base - t) @ R)[:, :2]  # back in the scan plane, prefiltered
        fit = fit_line(points_xy, config, self._rng, height=self.average_height, T_base_lidar=self.T_base_lidar,
                       outlier_span=span)
        if fit is None:
            return _Measurement(reason="no plausible plane", detail="no line hypothesis within the roll/pitch limits")
        count = int(np.count_nonzero(fit.inliers))
        inlier_base = points_base[fit.inliers]
        implied, slope = height_for_zero_pitch(fit.normal, fit.offset, self.T_base_lidar, self.average_height)
        # h_t scatters by pitch_t / k_t around the true height: gate it by the plausible pitch, not the height
        # band alone (a tight gate would truncate the scatter asymmetrically and bias the average).  A slope of
        # the other sign than the nominal line's is a wrong line (the weights must not cross zero).
        average = (self._height_weighted_sum, self._height_weight, self._height_count)
        if count >= config.min_inliers and math.isfinite(implied) and math.isfinite(slope) and (
                slope * self._nominal_slope > 0.0) and (
                abs(implied - config.nominal_height) <= config.height_band + config.max_pitch / abs(slope)):
            # k-weighted running mean over ~height_average_scans scans (plain sum first, then exponential)
            weighted_sum, weight, scans = average
            if scans == 0:  # the nominal height enters as height_prior_scans scans of this slope
                weight = config.height_prior_scans * slope
                weighted_sum = weight * config.nominal_height
            keep = 1.0 - 1.0 / config.height_average_scans if scans >= config.height_average_scans else 1.0
            self._height_weighted_sum = keep * weighted_sum + slope * implied
            self._height_weight = keep * weight + slope
            self._height_count = scans + 1
        height = self.average_height
        roll, pitch, valid = roll_pitch_from_line(fit.normal, fit.offset, height, self.T_base_lidar)
        if not bool(valid):
            measurement = _Measurement(inlier_count=count, reason="no line solution",
                                       detail=f"line at {abs(fit.offset):.2f} m has no pose at height {height:.3f} m")
        else:
            measurement = self._check(
                _Measurement(float(roll), float(pitch), height, count, count / points_xy.shape[0],
                             inlier_points_base=inlier_base),
                self._below_fraction(in_range, normal_from_roll_pitch(roll, pitch), height))
        if not measurement.ok:  # a rejected line (a raised bed, a hedge top) must not pull the long-run height
            self._height_weighted_sum, self._height_weight, self._height_count = average
        return measurement

    def _below_fraction(self, points_base: np.ndarray, normal: np.ndarray, offset: float) -> float:
        """Fraction of in-range points more than ``below_margin`` under the plane ``normal . p + offset = 0``."""
        if points_base.shape[0] == 0:
            return 0.0
        return float(np.count_nonzero(points_base @ normal + offset < -self.config.below_margin)) / points_base.shape[0]

    def _check(self, m: _Measurement, below_fraction: float) -> _Measurement:
        """Mark a measurement ok, or give the first failed acceptance test as its reason."""
        config = self.config
        if not (math.isfinite(m.roll) and math.isfinite(m.pitch) and math.isfinite(m.z)):
            m.reason, m.detail = "not finite", "estimate has non-finite values"
        elif m.inlier_count < config.min_inliers:
            m.reason, m.detail = "too few inliers", f"{m.inlier_count} < {config.min_inliers}"
        elif m.inlier_fraction < config.min_inlier_fraction:
            m.reason, m.detail = "low inlier fraction", f"{m.inlier_fraction:.3f} < {config.min_inlier_fraction}"
        elif abs(m.roll) > config.max_roll:
            m.reason, m.detail = "implausible roll", f"|{m.roll:.4f}| > {config.max_roll}"
        elif abs(m.pitch) > config.max_pitch:
            m.reason, m.detail = "implausible pitch", f"|{m.pitch:.4f}| > {config.max_pitch}"
        elif abs(m.z - config.nominal_height) > config.height_band:
            m.reason, m.detail = "implausible height", f"|{m.z:.4f} - {config.nominal_height}| > {config.height_band}"
        elif below_fraction > config.max_below_fraction:
            m.reason, m.detail = "points below ground", f"{below_fraction:.3f} > {config.max_below_fraction}"
        else:
            m.ok, m.reason = True, REASON_OK
        return m

    # -- main entry -----------------------------------------------------------------------------------------
    def process(self, cloud: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, GroundEstimate]:
        """Estimate the ground pose for one scan and return (levelled cloud in base_footprint, estimate).

        ``cloud``: structured array (flat or organized) in the lidar frame with numeric x, y, z, in metres once
        multiplied by ``coordinate_scale`` (line scan: the scan plane is z = 0 of the lidar frame).  The levelled
        cloud keeps every field, has float x, y, z (integer ones become float32), holds only the finite points
        (flattened), and has x, y, z range-smoothed if configured (:meth:`smooth_ranges`) and mapped lidar ->
        base_link -> base_footprint.
        """
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)) or stamp_ns < 0:
            raise StampError(f"stamp_ns={stamp_ns!r} must be a non-negative integer (ns)")
        if not isinstance(cloud, np.ndarray) or cloud.dtype.names is None:
            raise PointCloudFormatError("process() takes a structured numpy array with fields x, y, z")
        cloud = cloudlib.float_coordinates(cloud, self.config.coordinate_scale)
        self._rng = np.random.default_rng([self.config.random_state, int(stamp_ns)])
        flat = self.smooth_ranges(cloud).reshape(-1)
        finite = cloudlib.finite_mask(flat)
        kept = flat[finite]
        points = cloudlib.xyz(kept)
        config = self.config
        measurement = self._measure_line(points) if config.sensor == "linescan" else self._measure_plane(points)
        self._count("scans")

        imu = self._imu_at(int(stamp_ns))
        value: tuple[float, float, float] | None = None
        reason, detail = measurement.reason, measurement.detail
        if imu is not None and config.imu_mode == "replace":
            z = self._good[2] if self._good is not None else config.nominal_height
            if measurement.ok:
                z = measurement.z
                if measurement.inlier_points_base is not None:  # line scan: z measurable given roll/pitch
                    z = float(-(measurement.inlier_points_base @ normal_from_roll_pitch(*imu)).mean())
                    if not abs(z - config.nominal_height) <= config.height_band:
                        z = measurement.z
            value, reason = (imu[0], imu[1], z), REASON_IMU
            detail = "" if measurement.ok else f"lidar rejected: {measurement.reason} ({measurement.detail})"
        elif measurement.ok and imu is not None and config.imu_mode == "fuse":
            w = config.imu_weight
            value = (w * imu[0] + (1 - w) * measurement.roll, w * imu[1] + (1 - w) * measurement.pitch, measurement.z)
            reason = REASON_FUSED
        elif measurement.ok:
            value = (measurement.roll, measurement.pitch, measurement.z)

        accepted = value is not None
        if accepted:
            if self._good is not None and config.smoothing > 0.0:
                s = config.smoothing
                value = tuple(s * old + (1.0 - s) * new for old, new in zip(self._good, value))
            self._good = value
            self._count("accepted")
        else:
            self._count("rejected")
            if self._good is None:
                self._count(measurement.reason)  # counted under its own key as well as under 'nominal'
                reason = REASON_NOMINAL
                detail = f"{measurement.reason}: {measurement.detail}"
        self._count(reason)
        self._last_accepted = accepted
        roll, pitch, z = self._good if self._good is not None else self.nominal

        T_fp_base = footprint_from_base(roll, pitch, z)
        T_fp_lidar = T_fp_base @ self.T_base_lidar
        levelled = cloudlib.with_xyz(kept, cloudlib.transform_points(T_fp_lidar, points))
        for matrix in (T_fp_base, T_fp_lidar):
            matrix.flags.writeable = False
        normal = normal_from_roll_pitch(roll, pitch)
        normal.flags.writeable = False
        estimate = GroundEstimate(
            stamp_ns=int(stamp_ns), roll=float(roll), pitch=float(pitch), z=float(z), normal=normal,
            inlier_count=measurement.inlier_count, inlier_fraction=float(measurement.inlier_fraction),
            accepted=accepted, reason=reason, T_footprint_base=T_fp_base, T_footprint_lidar=T_fp_lidar,
            detail=detail, measured=(measurement.roll, measurement.pitch, measurement.z),
        )
        return levelled, estimate
