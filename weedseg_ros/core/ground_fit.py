"""Robust ground fits: a plane through 3-D lidar points, a line in a line scanner's scan plane.

Pure functions over numpy arrays (no state between calls; the random generator is passed in).  A hypothesis
is turned into the pose of base_link w.r.t. the ground and kept only when that pose is plausible; the rest are
scored together (RANSAC: inlier count; MLESAC as in paper 001: the likelihood of a Gaussian-inlier /
uniform-outlier mixture), and the best one is refined by least squares on its inliers.

Frames and conventions.  ``base_footprint`` is the frame on the ground under ``base_link`` with the same x, y
and yaw; ``T_footprint_base = [Ry(pitch) Rx(roll) | (0, 0, z)]`` (REP-103 rpy with yaw 0).  A ground point
``p_b`` in ``base_link`` satisfies ``e_z . (R p_b + t) = 0``, i.e. ``n . p_b + z = 0`` with
``n = R^T e_z = (-sin(pitch), cos(pitch) sin(roll), cos(pitch) cos(roll))``.  Hence
``roll = atan2(n_y, n_z)``, ``pitch = atan2(-n_x, hypot(n_y, n_z))`` and ``z`` = the plane offset ``h``
(height of the base_link origin above the plane).  A line scan gives two of the three unknowns; see
:func:`roll_pitch_from_line` and :func:`height_for_zero_pitch`.

The settings (``iterations``, ``inlier_threshold``, the plausible ``max_roll`` / ``max_pitch`` /
``height_band`` around ``nominal_height``, ...) are read from any object with :class:`FitSettings`' fields:
:class:`~weedseg_ros.core.ground.GroundConfig` is the one the pose corrector passes.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Protocol

import numpy as np

from weedseg_ros.core.transforms import make_transform, rotation_from_rpy

__all__ = [
    "FitSettings",
    "GroundFit",
    "MIN_HEIGHT_SLOPE",
    "RANSAC_CONFIDENCE",
    "fit_plane",
    "fit_line",
    "roll_pitch_from_normal",
    "normal_from_roll_pitch",
    "roll_pitch_from_line",
    "height_for_zero_pitch",
    "nominal_height_slope",
    "footprint_from_base",
]

_EPS = 1e-9
#: Line scan: least |d pitch / d height| (rad/m) of the nominal ground line.  Below it a scan plane turned
#: sideways hardly sees height, the long-run height average diverges (its weights cross zero), and a 1 deg
#: pitch error would scatter the implied height by more than 17 cm.
MIN_HEIGHT_SLOPE = 0.1


class FitSettings(Protocol):
    """What the fits read of their settings (the fields of :class:`~weedseg_ros.core.ground.GroundConfig`)."""

    method: str
    iterations: int
    max_iterations: int
    score_points: int
    inlier_threshold: float
    refine: bool
    ground_window: float
    max_roll: float
    max_pitch: float
    nominal_height: float
    height_band: float


@dataclasses.dataclass(frozen=True, eq=False)
class GroundFit:
    """Result of :func:`fit_plane` / :func:`fit_line`: unit normal (pointing up), offset, inlier mask."""

    normal: np.ndarray  # (3,) for a plane, (2,) for a line
    offset: float  # plane n.p + offset = 0
    inliers: np.ndarray  # bool mask over the points passed in
    hypotheses_valid: int  # hypotheses that passed the plausibility gate (all batches drawn)
    spread: float = math.nan  # plane: std of the inliers along their second principal axis (m)


# ---------------------------------------------------------------------------------------------------------
# Geometry helpers
# ---------------------------------------------------------------------------------------------------------
def normal_from_roll_pitch(roll: float | np.ndarray, pitch: float | np.ndarray) -> np.ndarray:
    """Ground normal in base_link for a base_link with this roll/pitch w.r.t. the ground (last axis 3)."""
    roll, pitch = np.broadcast_arrays(np.asarray(roll, dtype=np.float64), np.asarray(pitch, dtype=np.float64))
    return np.stack([-np.sin(pitch), np.cos(pitch) * np.sin(roll), np.cos(pitch) * np.cos(roll)], axis=-1)


def roll_pitch_from_normal(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) of base_link from the upward ground normal expressed in base_link (vectorised)."""
    n = np.asarray(normal, dtype=np.float64)
    return np.arctan2(n[..., 1], n[..., 2]), np.arctan2(-n[..., 0], np.hypot(n[..., 1], n[..., 2]))


def footprint_from_base(roll: float, pitch: float, z: float) -> np.ndarray:
    """4x4 ``T_footprint_base`` for base_link at height ``z`` with ``roll``/``pitch`` w.r.t. the ground."""
    return make_transform(rotation_from_rpy(roll, pitch, 0.0), (0.0, 0.0, z))


def _plausible(roll: np.ndarray, pitch: np.ndarray, height: np.ndarray, config: FitSettings) -> np.ndarray:
    return (
        np.isfinite(roll) & np.isfinite(pitch) & np.isfinite(height)
        & (np.abs(roll) <= config.max_roll) & (np.abs(pitch) <= config.max_pitch)
        & (np.abs(height - config.nominal_height) <= config.height_band)
    )


# MLESAC evaluates its likelihood on the hypotheses ranked best by a cheap count at twice the threshold.
_MLESAC_CANDIDATES = 32


def _score(residuals: np.ndarray, config: FitSettings, outlier_span: float) -> np.ndarray:
    """Hypothesis scores (higher is better) from (M, K) float32 absolute residuals.

    RANSAC: inlier count.  MLESAC: log-likelihood of a mixture of a zero-mean Gaussian (sigma = threshold / 2)
    for inliers and a uniform density over ``outlier_span`` for outliers; the mixing weight is estimated per
    hypothesis by three EM steps (Torr & Zisserman), so a hypothesis is rewarded for small residuals, not only
    for how many fall below the threshold.  To keep it cheap, the likelihood is evaluated only for the
    ``_MLESAC_CANDIDATES`` hypotheses with most points within twice the threshold (the others score -inf).
    """
    threshold = np.float32(config.inlier_threshold)
    if config.method == "ransac":
        return np.count_nonzero(residuals < threshold, axis=0).astype(np.float64)
    scores = np.full(residuals.shape[1], -np.inf)
    candidates = np.arange(residuals.shape[1])
    if residuals.shape[1] > _MLESAC_CANDIDATES:
        loose = np.count_nonzero(residuals < 2 * threshold, axis=0)
        candidates = np.argpartition(-loose, _MLESAC_CANDIDATES)[:_MLESAC_CANDIDATES]
    e = residuals[:, candidates]
    sigma = threshold / np.float32(2.0)
    gauss = np.exp(np.float32(-0.5) * (e / sigma) ** 2) * np.float32(1.0 / (math.sqrt(2.0 * math.pi) * sigma))
    uniform = np.float32(1.0 / max(outlier_span, config.inlier_threshold * 2.0))
    gamma = np.full(e.shape[1], 0.5, dtype=np.float32)
    for _ in range(3):
        p_in = gamma * gauss
        gamma = np.mean(p_in / (p_in + (1.0 - gamma) * uniform), axis=0)
    scores[candidates] = np.sum(np.log(gamma * gauss + (1.0 - gamma) * uniform), axis=0, dtype=np.float64)
    return scores


def _least_squares_normal(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, unit normal (smallest-eigenvalue eigenvector of the covariance) and the covariance's
    eigenvalues (ascending) of ``points`` (N, D)."""
    centroid = points.mean(axis=0)
    centred = points - centroid
    values, vectors = np.linalg.eigh(centred.T @ centred / points.shape[0])
    return centroid, vectors[:, 0], values


#: Probability that at least one hypothesis was drawn from ground points only, aimed for by the adaptive count.
RANSAC_CONFIDENCE = 0.99


def _trials_needed(inlier_fraction: float, sample_size: int) -> float:
    """Hypotheses for a clean (all-inlier) sample with :data:`RANSAC_CONFIDENCE` at this inlier fraction."""
    clean = inlier_fraction ** sample_size
    if clean >= 1.0:
        return 1.0
    if clean <= 0.0:
        return math.inf
    return math.log(1.0 - RANSAC_CONFIDENCE) / math.log1p(-clean)


def _best_refined(
    points: np.ndarray,
    normals: np.ndarray,
    offsets: np.ndarray,
    config: FitSettings,
    rng: np.random.Generator,
    outlier_span: float | None,
    *,
    upward: bool,
    more: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None,
) -> tuple[np.ndarray, float, np.ndarray, int]:
    """(normal, offset, inlier mask, hypotheses scored) of the best plausible hypothesis (planes or lines).

    Scores the hypotheses together on ``config.score_points`` random points of ``points`` (N, D) (RANSAC or
    MLESAC).  With ``more(k)`` (k more plausible hypotheses, drawn from the same sampler): while 0.7 times the
    best one's inlier fraction ``w`` leaves a clean sample of D points less likely than
    :data:`RANSAC_CONFIDENCE` after the hypotheses drawn so far (``log(0.01) / log(1 - (0.7 w)^D)``), another
    ``iterations`` are drawn, up to ``max_iterations``.
    Then takes the inliers of the best and, if ``config.refine``, refits by least squares on them twice.
    ``upward``: keep the refined normal's last component non-negative (a plane's normal points up).
    """
    n, dim = points.shape
    sample = points if n <= config.score_points else points[rng.choice(n, config.score_points, replace=False)]
    sample32 = sample.astype(np.float32)

    def residuals_of(hyp_normals: np.ndarray, hyp_offsets: np.ndarray) -> np.ndarray:
        return np.abs(sample32 @ hyp_normals.T.astype(np.float32) + hyp_offsets.astype(np.float32))

    residuals = residuals_of(normals, offsets)
    span = 2.0 * config.ground_window if outlier_span is None else outlier_span
    best = int(np.argmax(_score(residuals, config, span)))
    drawn = config.iterations
    while more is not None and drawn < config.max_iterations:
        fraction = np.count_nonzero(residuals[:, best] < config.inlier_threshold) / max(sample.shape[0], 1)
        # 0.7: the best hypothesis so far may be a wrong plane that caught more points than the ground: a
        # cautious estimate of the ground's fraction.
        if _trials_needed(0.7 * fraction, dim) <= drawn:
            break
        batch = min(config.iterations, config.max_iterations - drawn)
        extra_normals, extra_offsets = more(batch)
        drawn += batch
        if extra_normals.shape[0]:
            normals = np.concatenate([normals, extra_normals])
            offsets = np.concatenate([offsets, extra_offsets])
            residuals = np.concatenate([residuals, residuals_of(extra_normals, extra_offsets)], axis=1)
            best = int(np.argmax(_score(residuals, config, span)))
    normal, offset = normals[best], float(offsets[best])
    inliers = np.abs(points @ normal + offset) < config.inlier_threshold
    for _ in range(2 if config.refine else 0):
        if np.count_nonzero(inliers) < dim:
            break
        centroid, refined, _ = _least_squares_normal(points[inliers])
        if upward and refined[-1] < 0.0:
            refined = -refined
        normal, offset = refined, float(-refined @ centroid)
        inliers = np.abs(points @ normal + offset) < config.inlier_threshold
    return normal, offset, inliers, normals.shape[0]


def fit_plane(
    points: np.ndarray,
    config: FitSettings,
    rng: np.random.Generator,
    *,
    outlier_span: float | None = None,
) -> GroundFit | None:
    """Robust ground plane through ``points`` (N, 3, base_link coordinates); None if no plausible hypothesis.

    Draws ``config.iterations`` point triplets at once (more when the ground fraction is low, see
    :func:`_best_refined`), turns each into a plane with an upward normal, discards
    planes whose roll/pitch/height are implausible (this is what keeps the tops of a crop row, or a wall, from
    winning), scores the rest together on ``config.score_points`` random points (RANSAC or MLESAC), then takes
    the inliers of the best and, if ``config.refine``, refits by least squares twice.
    """
    n = points.shape[0]
    if n < 3:
        return None

    def hypotheses(count: int) -> tuple[np.ndarray, np.ndarray]:
        """``count`` triplets -> the plausible planes among them (unit upward normals, offsets)."""
        triplets = rng.integers(0, n, size=(count, 3))
        a, b, c = points[triplets[:, 0]], points[triplets[:, 1]], points[triplets[:, 2]]
        normals = np.cross(b - a, c - a)
        norms = np.linalg.norm(normals, axis=1)
        ok = norms > _EPS
        normals = normals[ok] / norms[ok, None]
        normals *= np.where(normals[:, 2] < 0.0, -1.0, 1.0)[:, None]
        offsets = -np.einsum("ij,ij->i", normals, a[ok])
        roll, pitch = roll_pitch_from_normal(normals)
        keep = _plausible(roll, pitch, offsets, config)
        return normals[keep], offsets[keep]

    normals, offsets = hypotheses(config.iterations)
    if not normals.shape[0]:
        return None
    normal, offset, inliers, valid = _best_refined(points, normals, offsets, config, rng, outlier_span,
                                                   upward=True, more=hypotheses)
    spread = math.sqrt(max(_least_squares_normal(points[inliers])[2][1], 0.0)) if inliers.sum() >= 3 else 0.0
    return GroundFit(normal, offset, inliers, valid, spread)


def roll_pitch_from_line(
    line_normal: np.ndarray,
    line_offset: np.ndarray | float,
    height: float | np.ndarray,
    T_base_lidar: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll and pitch of base_link from a ground line seen in the scan plane, with the height given.

    Geometry.  The scan plane is the lidar's ``z_l = 0`` plane; the measured ground line in it is
    ``a x + b y + c = 0`` with ``(a, b)`` unit (``line_normal``, ``line_offset`` = c).  Let the mounting be
    ``T_base_lidar = [R | t]`` and write ``u = R^T t`` (the lidar position in lidar axes).  The ground plane in
    base_link is ``n . p_b + h = 0`` (``n`` the upward normal, ``h`` the height of base_link, see module doc);
    with ``p_b = R p_l + t`` it is ``m . p_l + (m . u + h) = 0`` in the lidar frame, ``m = R^T n`` a unit
    vector (``m . u + h`` is the lidar's height above the ground).  Its intersection with ``z_l = 0`` is
    ``m_x x + m_y y + (m . u + h) = 0``, which must be the measured line up to a signed scale ``s``:
    ``m = (s a, s b, m_z)`` and ``m . u + h = s c``.  Substituting ``m . u = s (a u_x + b u_y) + m_z u_z`` and
    writing ``s = sin(beta)``, ``m_z = cos(beta)`` (unit length):

        A sin(beta) + u_z cos(beta) = -h,      A = a u_x + b u_y - c,

    i.e. ``sqrt(A^2 + u_z^2) sin(beta + psi) = -h`` with ``psi = atan2(u_z, A)``.  It has the two solutions
    ``beta = asin(-h / sqrt(A^2 + u_z^2)) - psi`` and ``pi - asin(...) - psi``; the one whose ``m`` is closer to
    the nominal ``R^T e_z`` is the physical one (the other is the mirror plane above the sensor).  Then
    ``n = R m`` and roll/pitch follow from :func:`roll_pitch_from_normal`.  No solution exists when
    ``|h| > sqrt(A^2 + u_z^2)`` (the line is too close to the sensor for that height): NaN is returned.

    Identifiability.  A line in a plane has two parameters (its direction and its distance from the sensor)
    while the ground pose has three (roll, pitch, h): each measured line is explained by a one-parameter family
    of poses.  For a lidar looking forward-down, the line's direction mostly fixes roll, and its distance a
    combination of pitch and height (tilting forward and lowering the robot both pull the line closer).  So
    ``h`` must come from elsewhere: paper 000 assumes roll and pitch average out over time, so ``h`` is chosen
    such that the pitch solved from every line averages to zero over the long run (see
    :func:`height_for_zero_pitch` and :class:`PoseCorrector`), or an IMU gives roll/pitch and then ``h`` is
    measured per scan.  Vectorised over leading dimensions.  Returns (roll, pitch, solution-valid mask).
    """
    ab = np.asarray(line_normal, dtype=np.float64)
    c = np.asarray(line_offset, dtype=np.float64)
    R, t = T_base_lidar[:3, :3], T_base_lidar[:3, 3]
    u = R.T @ t
    A = ab[..., 0] * u[0] + ab[..., 1] * u[1] - c
    radius = np.hypot(A, u[2])
    ratio = -np.asarray(height, dtype=np.float64) / np.maximum(radius, _EPS)
    valid = np.abs(ratio) <= 1.0
    base = np.arcsin(np.clip(ratio, -1.0, 1.0))
    psi = np.arctan2(u[2], A)
    m_nominal = R.T @ np.array([0.0, 0.0, 1.0])
    best_m = None
    best_dot = None
    for beta in (base - psi, np.pi - base - psi):
        s = np.sin(beta)
        m = np.stack([s * ab[..., 0], s * ab[..., 1], np.cos(beta)], axis=-1)
        dot = m @ m_nominal
        if best_m is None:
            best_m, best_dot = m, dot
        else:
            better = dot > best_dot
            best_m = np.where(better[..., None], m, best_m)
            best_dot = np.where(better, dot, best_dot)
    n = best_m @ R.T  # n = R m for each row
    roll, pitch = roll_pitch_from_normal(n)
    return np.where(valid, roll, np.nan), np.where(valid, pitch, np.nan), valid


def height_for_zero_pitch(
    line_normal: np.ndarray, line_offset: float, T_base_lidar: np.ndarray, guess: float, *, step: float = 0.01
) -> tuple[float, float]:
    """Height ``h_t`` at which a measured ground line means pitch 0, and the slope ``k_t = d pitch / d h``.

    Three secant steps on ``pitch(h)`` from :func:`roll_pitch_from_line` (nearly linear in ``h``).  The pose
    corrector's long-run height is the k-weighted mean ``sum(k_t h_t) / sum(k_t)``: since
    ``pitch_t(h) ~ pitch_true_t + k_t (h - h_true)``, that is the height at which the solved pitches average to
    zero, and it is unbiased when the true pitch averages to zero.  (The plain mean of ``h_t`` is not: the
    line's look-ahead distance, hence ``k_t``, shrinks as the robot pitches forward, which biases it by about
    ``E[pitch * look-ahead]``, ~1 cm at 3 degrees of pitch noise.)  Returns (nan, nan) without a solution.
    """
    h0, h1 = float(guess), float(guess) + step
    p0 = float(roll_pitch_from_line(line_normal, line_offset, h0, T_base_lidar)[1])
    slope = math.nan
    for _ in range(3):
        p1 = float(roll_pitch_from_line(line_normal, line_offset, h1, T_base_lidar)[1])
        if not (math.isfinite(p0) and math.isfinite(p1)) or abs(p1 - p0) < 1e-15:
            return (h1, slope) if math.isfinite(slope) and abs(p1) < 1e-12 else (math.nan, math.nan)
        slope = (p1 - p0) / (h1 - h0)
        h0, p0, h1 = h1, p1, h1 - p1 / slope
    return h1, slope


def nominal_height_slope(T_base_lidar: np.ndarray, nominal_height: float) -> float:
    """``k = d pitch / d h`` of the ground line a line scanner sees at the nominal pose (level, at
    ``nominal_height``); NaN if the scan plane does not cut the level ground."""
    R, t = T_base_lidar[:3, :3], T_base_lidar[:3, 3]
    normal = R.T @ np.array([0.0, 0.0, 1.0])  # the ground normal in the lidar frame; its line in the scan plane:
    norm = float(np.hypot(normal[0], normal[1]))
    if norm < _EPS:
        return math.nan
    return height_for_zero_pitch(normal[:2] / norm, (float(t[2]) + nominal_height) / norm, T_base_lidar,
                                 nominal_height)[1]


def fit_line(
    points_xy: np.ndarray,
    config: FitSettings,
    rng: np.random.Generator,
    *,
    height: float,
    T_base_lidar: np.ndarray,
    outlier_span: float | None = None,
) -> GroundFit | None:
    """Robust ground line ``n . p + offset = 0`` in the scan plane (``points_xy`` (N, 2), lidar frame).

    Like :func:`fit_plane` with point pairs: each hypothesis line is turned into roll/pitch with
    :func:`roll_pitch_from_line` at the given ``height`` and dropped if implausible, the rest scored together,
    the best refined by total least squares on its inliers.  None if no plausible hypothesis.
    """
    n = points_xy.shape[0]
    if n < 2:
        return None

    def hypotheses(count: int) -> tuple[np.ndarray, np.ndarray]:
        """``count`` point pairs -> the lines among them with a plausible pose at ``height``."""
        pairs = rng.integers(0, n, size=(count, 2))
        a, b = points_xy[pairs[:, 0]], points_xy[pairs[:, 1]]
        direction = b - a
        length = np.linalg.norm(direction, axis=1)
        ok = length > _EPS
        normals = np.stack([-direction[ok, 1], direction[ok, 0]], axis=1) / length[ok, None]
        offsets = -np.einsum("ij,ij->i", normals, a[ok])
        roll, pitch, _ = roll_pitch_from_line(normals, offsets, height, T_base_lidar)
        keep = _plausible(roll, pitch, np.full(roll.shape, config.nominal_height), config)
        return normals[keep], offsets[keep]

    normals, offsets = hypotheses(config.iterations)
    if not normals.shape[0]:
        return None
    normal, offset, inliers, valid = _best_refined(points_xy, normals, offsets, config, rng, outlier_span,
                                                   upward=False, more=hypotheses)
    return GroundFit(normal, offset, inliers, valid)
