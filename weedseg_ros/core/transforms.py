"""Rotations, quaternions and 4x4 rigid transforms (ROS REP-103 conventions).

Roll-pitch-yaw are fixed-axis angles about x, y, z applied in that order, i.e.
``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``, exactly what ``tf2`` uses for ``setRPY``.  Quaternions are in the ROS
message order ``(x, y, z, w)``.  Transforms are ``T_a_b`` matrices mapping points in frame b into frame a.
Every function accepts a single value or a stack (leading dimensions broadcast), so the same code serves one
extrinsic and a trajectory of thousands of poses.  Bad input raises :class:`TransformError` (or
:class:`ConfigError` for a configured extrinsic), never a bare numpy error.
"""

from __future__ import annotations

import math
from typing import Iterator, Sequence

import numpy as np

from weedseg_ros.errors import ConfigError, InputRejected, TransformError

__all__ = [
    "rotation_from_rpy",
    "rpy_from_rotation",
    "quaternion_to_rotation",
    "rotation_to_quaternion",
    "make_transform",
    "invert_transform",
    "extrinsic_from_xyzrpy",
    "interpolate_transform",
    "interpolate_points",
    "yaw_from_rotation",
    "planar_transform",
    "rotation_angle",
    "check_transform",
    "require_frame",
]

# Below this quaternion norm the direction is numerically meaningless (message filled with zeros).
_MIN_QUATERNION_NORM = 1e-9
# cos(pitch) below which roll and yaw are not separable (gimbal lock): roll is then reported as 0.
_GIMBAL_EPS = 1e-9


def _rotation_one(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """:func:`quaternion_to_rotation` of one quaternion, the same steps in scalar arithmetic."""
    if not all(math.isfinite(v) for v in (qx, qy, qz, qw)):
        raise TransformError("quaternion is not finite")
    largest = max(abs(qx), abs(qy), abs(qz), abs(qw))
    if largest < _MIN_QUATERNION_NORM:
        raise TransformError("quaternion has (near) zero norm; it does not describe a rotation")
    qx, qy, qz, qw = qx / largest, qy / largest, qz / largest, qw / largest
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    return np.array([
        [1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qz * qw), 2.0 * (qx * qz + qy * qw)],
        [2.0 * (qx * qy + qz * qw), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qx * qw)],
        [2.0 * (qx * qz - qy * qw), 2.0 * (qy * qz + qx * qw), 1.0 - 2.0 * (qx * qx + qy * qy)],
    ])


def _finite_array(value: object, what: str, shape_tail: tuple[int, ...] = ()) -> np.ndarray:
    """``value`` as float64 with the given trailing shape, or :class:`TransformError`."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TransformError(f"{what} is not numeric: {value!r}") from err
    if shape_tail and array.shape[-len(shape_tail):] != shape_tail:
        raise TransformError(f"{what} must have trailing shape {shape_tail}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise TransformError(f"{what} is not finite")
    return array


def _rotation_array(rotation: object) -> np.ndarray:
    return _finite_array(rotation, "rotation matrix", (3, 3))


def rotation_from_rpy(roll: float | np.ndarray, pitch: float | np.ndarray, yaw: float | np.ndarray) -> np.ndarray:
    """Rotation ``Rz(yaw) Ry(pitch) Rx(roll)``; (3, 3), or (..., 3, 3) for broadcast angle arrays."""
    r, p, y = np.broadcast_arrays(*(_finite_array(a, name) for a, name in ((roll, "roll"), (pitch, "pitch"), (yaw, "yaw"))))
    cr, sr = np.cos(r), np.sin(r)
    cp, sp = np.cos(p), np.sin(p)
    cy, sy = np.cos(y), np.sin(y)
    out = np.empty(r.shape + (3, 3), dtype=np.float64)
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def rpy_from_rotation(rotation: np.ndarray) -> tuple:
    """(roll, pitch, yaw) of a rotation, pitch in [-pi/2, pi/2]; at gimbal lock roll is 0 and yaw absorbs it.

    Returns floats for one (3, 3) matrix, arrays for a stack.
    """
    R = _rotation_array(rotation)
    cos_pitch = np.hypot(R[..., 0, 0], R[..., 1, 0])
    pitch = np.arctan2(-R[..., 2, 0], cos_pitch)
    locked = cos_pitch < _GIMBAL_EPS
    roll = np.where(locked, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    # At gimbal lock only yaw - sign(pitch)*roll is observable; with roll = 0 it is read from the second column.
    yaw = np.where(locked, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    if R.ndim == 2:
        return float(roll), float(pitch), float(yaw)
    return roll, pitch, yaw


def yaw_from_rotation(rotation: np.ndarray) -> float | np.ndarray:
    """Heading (yaw of the REP-103 roll-pitch-yaw decomposition) of a rotation or a stack of them."""
    return rpy_from_rotation(rotation)[2]


def quaternion_to_rotation(
    x: float | np.ndarray, y: float | np.ndarray, z: float | np.ndarray, w: float | np.ndarray
) -> np.ndarray:
    """Rotation of the quaternion (x, y, z, w), normalised first; :class:`TransformError` if non-finite or ~0."""
    if all(isinstance(v, float) for v in (x, y, z, w)):  # one quaternion of Python floats: scalar arithmetic
        return _rotation_one(x, y, z, w)
    qx, qy, qz, qw = np.broadcast_arrays(*(_finite_array(v, "quaternion") for v in (x, y, z, w)))
    # Divide by the largest component first so that squaring cannot overflow (or underflow) the norm.
    largest = np.maximum(np.maximum(np.abs(qx), np.abs(qy)), np.maximum(np.abs(qz), np.abs(qw)))
    if np.any(largest < _MIN_QUATERNION_NORM):
        raise TransformError("quaternion has (near) zero norm; it does not describe a rotation")
    qx, qy, qz, qw = qx / largest, qy / largest, qz / largest, qw / largest
    norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    qx, qy, qz, qw = qx / norm, qy / norm, qz / norm, qw / norm
    out = np.empty(qx.shape + (3, 3), dtype=np.float64)
    out[..., 0, 0] = 1.0 - 2.0 * (qy * qy + qz * qz)
    out[..., 0, 1] = 2.0 * (qx * qy - qz * qw)
    out[..., 0, 2] = 2.0 * (qx * qz + qy * qw)
    out[..., 1, 0] = 2.0 * (qx * qy + qz * qw)
    out[..., 1, 1] = 1.0 - 2.0 * (qx * qx + qz * qz)
    out[..., 1, 2] = 2.0 * (qy * qz - qx * qw)
    out[..., 2, 0] = 2.0 * (qx * qz - qy * qw)
    out[..., 2, 1] = 2.0 * (qy * qz + qx * qw)
    out[..., 2, 2] = 1.0 - 2.0 * (qx * qx + qy * qy)
    return out


def rotation_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[x, y, z, w]`` (w >= 0) of a rotation; (4,) or (..., 4) for a stack.

    Uses the branch of Shepperd's method with the largest diagonal term, so it is accurate for every angle
    (the plain ``w = sqrt(1 + trace) / 2`` formula loses all precision near 180 degrees).
    """
    R = _rotation_array(rotation)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate (unnormalised) quaternions, each scaled by 4*q_i for its largest component i.
    candidates = np.stack(
        [
            np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1], 1.0 + trace], -1),
            np.stack([1.0 + m00 - m11 - m22, R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 2, 1] - R[..., 1, 2]], -1),
            np.stack([R[..., 0, 1] + R[..., 1, 0], 1.0 - m00 + m11 - m22, R[..., 1, 2] + R[..., 2, 1], R[..., 0, 2] - R[..., 2, 0]], -1),
            np.stack([R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1], 1.0 - m00 - m11 + m22, R[..., 1, 0] - R[..., 0, 1]], -1),
        ],
        axis=-2,
    )
    choice = np.argmax(np.stack([trace, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(candidates, choice[..., None, None], axis=-2)[..., 0, :]
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < _MIN_QUATERNION_NORM):
        raise TransformError("matrix is not a rotation (degenerate quaternion)")
    q = q / norm
    return np.where(q[..., 3:4] < 0.0, -q, q)


def make_transform(rotation: np.ndarray, translation: Sequence[float] | np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform (or a stack) from rotation (..., 3, 3) and translation (..., 3)."""
    R = _rotation_array(rotation)
    t = _finite_array(translation, "translation", (3,))
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    out = np.zeros(shape + (4, 4), dtype=np.float64)
    out[..., :3, :3] = R
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def check_transform(transform: np.ndarray, *, tolerance: float = 1e-6) -> np.ndarray:
    """``transform`` as float64 (..., 4, 4) if finite and rigid (orthonormal, det +1, last row 0 0 0 1)."""
    T = _finite_array(transform, "transform", (4, 4))
    R = T[..., :3, :3]
    gram = np.swapaxes(R, -1, -2) @ R
    if np.any(np.abs(gram - np.eye(3)) > tolerance) or np.any(np.linalg.det(R) < 0.0):
        raise TransformError("transform rotation block is not a proper rotation")
    if np.any(np.abs(T[..., 3, :] - (0.0, 0.0, 0.0, 1.0)) > tolerance):
        raise TransformError("transform last row is not [0, 0, 0, 1]")
    return T


def invert_transform(transform: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (``T_b_a`` from ``T_a_b``) using R^T, exact for rigid matrices."""
    T = _finite_array(transform, "transform", (4, 4))
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def extrinsic_from_xyzrpy(values: Sequence[float]) -> np.ndarray:
    """4x4 ``T_parent_child`` from a configured ``[x, y, z, roll, pitch, yaw]`` (metres, radians).

    Raises :class:`ConfigError` (it comes from a parameter file) on a wrong length or a non-finite value.
    """
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"extrinsic {values!r} is not a list of 6 numbers") from err
    if array.shape != (6,):
        raise ConfigError(f"extrinsic must be [x, y, z, roll, pitch, yaw] (6 numbers), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ConfigError(f"extrinsic {array.tolist()} has non-finite values")
    return make_transform(rotation_from_rpy(array[3], array[4], array[5]), array[:3])


def planar_transform(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 transform of a planar pose (x, y, heading), as odometry publishes for a ground robot."""
    if all(isinstance(v, (float, int, np.floating)) for v in (x, y, yaw)):
        x, y, yaw = float(x), float(y), float(yaw)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise TransformError(f"planar pose ({x}, {y}, {yaw}) is not finite")
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    return make_transform(rotation_from_rpy(0.0, 0.0, yaw), np.stack(np.broadcast_arrays(
        _finite_array(x, "x"), _finite_array(y, "y"), np.zeros_like(_finite_array(yaw, "yaw"))), -1))


def rotation_angle(rotation: np.ndarray) -> float | np.ndarray:
    """Angle (radians, in [0, pi]) of a rotation, e.g. of ``R0.T @ R1`` to measure how far a pose turned."""
    if isinstance(rotation, np.ndarray) and rotation.shape == (3, 3):
        x, y, z, w = _quaternion_one(_rotation_array(rotation).tolist())
        return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    q = rotation_to_quaternion(rotation)
    angle = 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), q[..., 3])
    return float(angle) if np.ndim(angle) == 0 else angle


def _slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions along the shorter arc; alpha (...,) broadcast."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe_sin = np.where(near, 1.0, sin_theta)
    w0 = np.where(near, 1.0 - alpha, np.sin((1.0 - alpha) * theta) / safe_sin)
    w1 = np.where(near, alpha, np.sin(alpha * theta) / safe_sin)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def interpolate_transform(T0: np.ndarray, T1: np.ndarray, alpha: float | np.ndarray) -> np.ndarray:
    """Pose between ``T0`` (alpha=0) and ``T1`` (alpha=1): slerp rotation, lerp translation.

    ``alpha`` may be an array (many interpolants at once -> (..., 4, 4)) and may lie slightly outside [0, 1]
    for short extrapolation.  ``T0``/``T1`` may also be broadcast-compatible stacks.
    """
    A = _finite_array(T0, "T0", (4, 4))
    B = _finite_array(T1, "T1", (4, 4))
    a = _finite_array(alpha, "alpha")
    if A.shape == (4, 4) and B.shape == (4, 4) and a.ndim == 0:
        return _interpolate_one(A, B, float(a))
    q0 = rotation_to_quaternion(A[..., :3, :3])
    q1 = rotation_to_quaternion(B[..., :3, :3])
    shape = np.broadcast_shapes(q0.shape[:-1], a.shape)
    q = _slerp(np.broadcast_to(q0, shape + (4,)), np.broadcast_to(q1, shape + (4,)), np.broadcast_to(a, shape))
    t = A[..., :3, 3] + a[..., None] * (B[..., :3, 3] - A[..., :3, 3])
    return make_transform(quaternion_to_rotation(q[..., 0], q[..., 1], q[..., 2], q[..., 3]), t)


def _quaternion_one(R: list[list[float]]) -> tuple[float, float, float, float]:
    """:func:`rotation_to_quaternion` of one rotation (nested lists), in scalar arithmetic."""
    m00, m11, m22 = R[0][0], R[1][1], R[2][2]
    trace = m00 + m11 + m22
    candidates = (
        (R[2][1] - R[1][2], R[0][2] - R[2][0], R[1][0] - R[0][1], 1.0 + trace),
        (1.0 + m00 - m11 - m22, R[0][1] + R[1][0], R[0][2] + R[2][0], R[2][1] - R[1][2]),
        (R[0][1] + R[1][0], 1.0 - m00 + m11 - m22, R[1][2] + R[2][1], R[0][2] - R[2][0]),
        (R[0][2] + R[2][0], R[1][2] + R[2][1], 1.0 - m00 - m11 + m22, R[1][0] - R[0][1]),
    )
    diagonal = (trace, m00, m11, m22)
    q = candidates[diagonal.index(max(diagonal))]  # the first maximum, as np.argmax
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if norm < _MIN_QUATERNION_NORM:
        raise TransformError("matrix is not a rotation (degenerate quaternion)")
    sign = -1.0 if q[3] / norm < 0.0 else 1.0
    return tuple(sign * c / norm for c in q)  # type: ignore[return-value]


def _interpolate_one(A: np.ndarray, B: np.ndarray, alpha: float) -> np.ndarray:
    """:func:`interpolate_transform` of one pair of 4x4 poses and one alpha, in scalar arithmetic (the same
    steps as the vectorised path: Shepperd quaternions, slerp along the shorter arc, lerp of the translation)."""
    a_rows, b_rows = A.tolist(), B.tolist()
    q0, q1 = _quaternion_one(a_rows), _quaternion_one(b_rows)
    dot = sum(c0 * c1 for c0, c1 in zip(q0, q1))
    if dot < 0.0:
        q1 = tuple(-c for c in q1)
    theta = math.acos(min(max(abs(dot), -1.0), 1.0))
    sin_theta = math.sin(theta)
    if sin_theta < 1e-9:
        w0, w1 = 1.0 - alpha, alpha
    else:
        w0, w1 = math.sin((1.0 - alpha) * theta) / sin_theta, math.sin(alpha * theta) / sin_theta
    q = [w0 * c0 + w1 * c1 for c0, c1 in zip(q0, q1)]
    norm = math.sqrt(sum(c * c for c in q))
    out = np.eye(4)
    out[:3, :3] = _rotation_one(*(c / norm for c in q))
    out[:3, 3] = [a_rows[i][3] + alpha * (b_rows[i][3] - a_rows[i][3]) for i in range(3)]
    return out


# Below this |angle| (rad) sine and versine come from their Taylor series, else from np.sin.
_SERIES_ANGLE = 0.25
# A series stops at the first term whose bound on what follows is below this (absolute, |angle| <= 0.25).
_SERIES_TOLERANCE = 1e-18
# Points per block of interpolate_points: its work rows (~0.9 MB) stay in cache and are reused block to block.
_BLOCK = 4096
# Mean points per run of one pose pair from which interpolate_points takes each run's coefficients as numbers.
_MIN_RUN = 512


def _series_terms(largest: float, first_power: int) -> tuple[float, ...]:
    """Taylor coefficients of sin (``first_power`` 1) or versine (2), highest power first, for |x| <= largest."""
    terms = []
    power = first_power
    while True:
        terms.append((-1.0) ** ((power - first_power) // 2) / math.factorial(power))
        power += 2
        if largest ** power / math.factorial(power) < _SERIES_TOLERANCE:
            return tuple(reversed(terms))


def _sine_versine(theta: np.ndarray, sine: np.ndarray, versine: np.ndarray, square: np.ndarray) -> None:
    """``sin(theta)`` into ``sine`` and ``1 - cos(theta)`` into ``versine`` (no cancellation near 0), float64;
    ``square`` is scratch space.  All four have the same shape."""
    largest = max(float(theta.max()), -float(theta.min())) if theta.size else 0.0
    if largest > _SERIES_ANGLE:
        np.sin(theta, out=sine)
        np.multiply(theta, 0.5, out=versine)
        np.sin(versine, out=versine)
        np.square(versine, out=versine)
        versine *= 2.0
        return
    np.square(theta, out=square)
    for out, first_power in ((sine, 1), (versine, 2)):
        terms = _series_terms(largest, first_power)
        out.fill(terms[0])
        for coefficient in terms[1:]:
            out *= square
            out += coefficient
        out *= theta if first_power == 1 else square


def interpolate_points(
    T0: np.ndarray,
    T1: np.ndarray,
    pair: np.ndarray,
    alpha: np.ndarray,
    points: np.ndarray,
    anchor: np.ndarray | None = None,
) -> np.ndarray:
    """Point ``i`` mapped by ``anchor @ interpolate_transform(T0[pair[i]], T1[pair[i]], alpha[i])``, (N, 3).

    ``T0``/``T1`` (P, 4, 4) are a few pose pairs, ``pair`` (N,) picks each point's pair and ``alpha`` (N,) its
    fraction (outside [0, 1] extrapolates), ``points`` is (N, 3); ``anchor`` (4, 4) defaults to the identity.
    The rotation is the quaternion slerp of :func:`interpolate_transform`, computed without a matrix per
    point: each pair's relative rotation ``R0^T R1`` (shorter arc) becomes an axis and an angle once, and each
    point is turned by ``alpha`` times that angle about that axis (Rodrigues), then by ``anchor @ R0``;
    translations are interpolated linearly.  Float64 throughout; points are processed in blocks that reuse
    one small set of work arrays.  The result is the transposed view of a C-contiguous (3, N) array.
    """
    A = _finite_array(T0, "T0", (4, 4)).reshape(-1, 4, 4)
    B = _finite_array(T1, "T1", (4, 4)).reshape(-1, 4, 4)
    p = _finite_array(points, "points", (3,))
    a = _finite_array(alpha, "alpha").reshape(-1)
    index = np.asarray(pair).reshape(-1)
    if A.shape != B.shape or p.ndim != 2 or index.shape != a.shape or a.shape[0] != p.shape[0]:
        raise TransformError(f"interpolate_points: T0 {A.shape}, T1 {B.shape}, pair {index.shape}, alpha "
                             f"{a.shape} and points {p.shape} do not match")
    if index.dtype.kind not in "iu" or (index.size and (index.min() < 0 or index.max() >= A.shape[0])):
        raise TransformError(f"interpolate_points: pair must index the {A.shape[0]} pose pairs")
    M = np.eye(4) if anchor is None else _finite_array(anchor, "anchor", (4, 4))
    q0, q1 = np.split(rotation_to_quaternion(np.concatenate([A[:, :3, :3], B[:, :3, :3]])), 2)
    # Relative rotation conj(q0) * q1 on the shorter arc (the sign _slerp picks), as unit axis and angle.
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[:, None] < 0.0, -q1, q1)
    relative = q0[:, 3:] * q1[:, :3] - q1[:, 3:] * q0[:, :3] - np.cross(q0[:, :3], q1[:, :3])
    length = np.linalg.norm(relative, axis=-1)
    angle = 2.0 * np.arctan2(length, np.abs(dot))
    axis = np.where(length[:, None] > 0.0, relative / np.where(length > 0.0, length, 1.0)[:, None], (0.0, 0.0, 1.0))
    rotation = M[:3, :3] @ quaternion_to_rotation(q0[:, 0], q0[:, 1], q0[:, 2], q0[:, 3])  # (P, 3, 3)
    offset = A[:, :3, 3] @ M[:3, :3].T + M[:3, 3]
    step = (B[:, :3, 3] - A[:, :3, 3]) @ M[:3, :3].T
    # About z only (planar odometry: the axes are exactly +-z), each point turns in x-y by the signed angle.
    planar = not np.any(axis[:, :2])
    if planar:
        angle = angle * axis[:, 2]
    # Per pair, one contiguous row each: angle, axis (3), (anchor @ R0) row by row (9), offset (3), step (3).
    table = np.concatenate([angle[None], axis.T, rotation.reshape(-1, 9).T, offset.T, step.T])
    n = p.shape[0]
    rows = np.empty((3, n), dtype=np.float64)
    work = np.empty((9, min(n, _BLOCK)))
    for start, stop, coefficients in _blocks(table, index, planar):
        _turn_block(coefficients, a[start:stop], p[start:stop], rows[:, start:stop], work[:, :stop - start], planar)
    return rows.T


def _blocks(table: np.ndarray, index: np.ndarray, planar: bool) -> Iterator[tuple[int, int, Sequence]]:
    """(start, stop, coefficients) of the blocks of :func:`interpolate_points`, at most ``_BLOCK`` points each.

    Where the points come in long runs of one pair (a scan in time order) the blocks follow the runs and the
    coefficients are that pair's 19 numbers; otherwise they are 19 rows gathered per point (a view of one
    buffer, overwritten by the next block).
    """
    n = index.shape[0]
    starts = np.flatnonzero(index[1:] != index[:-1]) + 1
    if starts.size + 1 <= n // _MIN_RUN:
        bounds = np.concatenate([[0], starts, [n]]).tolist()
        for first, last in zip(bounds[:-1], bounds[1:]):
            coefficients = table[:, index[first]].tolist()
            for start in range(first, last, _BLOCK):
                yield start, min(start + _BLOCK, last), coefficients
        return
    gathered = np.empty((table.shape[0], min(n, _BLOCK)))
    for start in range(0, n, _BLOCK):
        stop = min(start + _BLOCK, n)
        coefficients = gathered[:, :stop - start]
        for j, (coefficient, row) in enumerate(zip(table, coefficients)):
            if not (planar and 1 <= j <= 3):  # the axis is only read by the general rotation
                np.take(coefficient, index[start:stop], out=row, mode="clip")  # "clip": unbuffered, pair checked
        yield start, stop, coefficients


def _turn_block(coefficients: Sequence, alpha: np.ndarray, points: np.ndarray, out: np.ndarray, work: np.ndarray,
                planar: bool) -> None:
    """One block of :func:`interpolate_points` into ``out`` (3, B): ``coefficients`` are the 19 pair
    coefficients (angle, axis, rotation, offset, step), as numbers or as rows (B,); ``work`` (9, B) is scratch."""
    angle, kx, ky, kz = coefficients[:4]
    rotation, offset, step = coefficients[4:13], coefficients[13:16], coefficients[16:19]
    theta, sine, versine, along, tx, ty, tz, gathered, scratch = work
    np.multiply(angle, alpha, out=theta)
    _sine_versine(theta, sine, versine, scratch)
    cosine = np.subtract(1.0, versine, out=theta)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    if planar:
        for turned, c, u, sign in ((tx, x, y, -1.0), (ty, y, x, 1.0)):  # cos c -+ sin u
            np.multiply(sine, u, out=scratch)
            np.multiply(cosine, c, out=turned)
            if sign > 0:
                turned += scratch
            else:
                turned -= scratch
        tz = z
    else:
        np.multiply(kx, x, out=along)
        for k, c in ((ky, y), (kz, z)):
            np.multiply(k, c, out=scratch)
            along += scratch
        along *= versine  # (1 - cos) (k . p)
        # turned = cos p + sin (k x p) + (1 - cos)(k . p) k
        for turned, c, u, v, ku, kv, k in ((tx, x, y, z, ky, kz, kx), (ty, y, z, x, kz, kx, ky),
                                           (tz, z, x, y, kx, ky, kz)):
            np.multiply(ku, v, out=turned)
            np.multiply(kv, u, out=scratch)
            turned -= scratch
            turned *= sine
            np.multiply(cosine, c, out=scratch)
            turned += scratch
            np.multiply(along, k, out=scratch)
            turned += scratch
    # out = (anchor @ R0) turned + offset + alpha step
    for axis in range(3):
        np.multiply(step[axis], alpha, out=scratch)
        scratch += offset[axis]
        for column, turned in enumerate((tx, ty, tz)):
            np.multiply(rotation[3 * axis + column], turned, out=gathered)
            scratch += gathered
        out[axis] = scratch


def require_frame(frame_id: str, expected: str, what: str) -> None:
    """Raise :class:`InputRejected` (``wrong_frame``) unless ``frame_id`` is ``expected`` (a leading '/', which
    some ROS 1 era drivers still send, is ignored)."""
    if str(frame_id).lstrip("/") != expected:
        raise InputRejected("wrong_frame", f"{what} is in frame {frame_id!r}, expected {expected!r}")
