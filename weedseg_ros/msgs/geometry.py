"""geometry_msgs / nav_msgs / sensor_msgs pose-like messages <-> 4x4 homogeneous matrices.

A Pose / Transform of frame ``child`` expressed in frame ``parent`` becomes ``T_parent_child``
(``p_parent = T @ p_child``).  Quaternions are normalised (via :mod:`weedseg_ros.core.transforms`); a
non-finite value, a zero quaternion or a missing field raises :class:`~weedseg_ros.errors.TransformError`.
Stamped wrappers (PoseStamped, PoseWithCovariance(Stamped), TransformStamped) are unwrapped.  Works on rclpy
and duck-typed (rosbags) messages.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
from geometry_msgs.msg import Pose, Transform

from weedseg_ros.core.transforms import check_transform, make_transform, quaternion_to_rotation, rotation_to_quaternion
from weedseg_ros.errors import TransformError
from weedseg_ros.msgs.time import stamp_to_ns

__all__ = [
    "pose_to_matrix",
    "matrix_to_pose",
    "transform_to_matrix",
    "matrix_to_transform",
    "odometry_to_matrix",
    "imu_to_rotation",
]


def _get(msg: Any, name: str) -> Any:
    try:
        return getattr(msg, name)
    except AttributeError as err:
        raise TransformError(f"{type(msg).__name__} has no field {name!r}") from err


def _components(msg: Any, names: str) -> list[float]:
    values = []
    for name in names:
        value = _get(msg, name)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise TransformError(f"{type(msg).__name__}.{name}={value!r} is not a number")
        values.append(float(value))
    if not np.all(np.isfinite(values)):
        raise TransformError(f"{type(msg).__name__} has non-finite values {values}")
    return values


def _rotation(quaternion_msg: Any) -> np.ndarray:
    return quaternion_to_rotation(*_components(quaternion_msg, "xyzw"))


def _unwrap(msg: Any, inner: str, marker: str) -> Any:
    """Follow ``.inner`` (e.g. PoseStamped.pose, PoseWithCovariance.pose) until the object has ``marker``."""
    for _ in range(3):
        if hasattr(msg, marker) or not hasattr(msg, inner):
            break
        msg = getattr(msg, inner)
    return msg


def pose_to_matrix(pose_msg: Any) -> np.ndarray:
    """``T_frame_body`` of a geometry_msgs/Pose (or a stamped / with-covariance wrapper of one)."""
    pose = _unwrap(pose_msg, "pose", "position")
    return make_transform(_rotation(_get(pose, "orientation")), _components(_get(pose, "position"), "xyz"))


def transform_to_matrix(transform_msg: Any) -> np.ndarray:
    """``T_parent_child`` of a geometry_msgs/Transform (or TransformStamped)."""
    transform = _unwrap(transform_msg, "transform", "translation")
    return make_transform(_rotation(_get(transform, "rotation")), _components(_get(transform, "translation"), "xyz"))


def _checked(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = check_transform(T, tolerance=1e-6)
    if T.shape != (4, 4):
        raise TransformError(f"expected one 4x4 transform, got shape {T.shape}")
    return T[:3, 3], rotation_to_quaternion(T[:3, :3])


def matrix_to_pose(T: np.ndarray) -> Pose:
    """geometry_msgs/Pose of a rigid 4x4 matrix (:class:`TransformError` if not finite and rigid)."""
    translation, quaternion = _checked(T)
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in translation)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in quaternion)
    return pose


def matrix_to_transform(T: np.ndarray) -> Transform:
    """geometry_msgs/Transform of a rigid 4x4 matrix (for tf broadcasts)."""
    translation, quaternion = _checked(T)
    transform = Transform()
    transform.translation.x, transform.translation.y, transform.translation.z = (float(v) for v in translation)
    r = transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in quaternion)
    return transform


def odometry_to_matrix(odom_msg: Any) -> tuple[int, np.ndarray]:
    """``(stamp_ns, T_odom_base)`` of a nav_msgs/Odometry (StampError for a bad stamp)."""
    stamp_ns = stamp_to_ns(_get(_get(odom_msg, "header"), "stamp"))
    return stamp_ns, pose_to_matrix(_get(_get(odom_msg, "pose"), "pose"))


def imu_to_rotation(imu_msg: Any) -> np.ndarray:
    """Orientation of a sensor_msgs/Imu as a 3x3 rotation (IMU frame in its reference frame).

    REP 145 / sensor_msgs: ``orientation_covariance[0] == -1`` means the IMU gives no orientation, which
    raises :class:`TransformError` rather than returning the meaningless quaternion.
    """
    covariance = _get(imu_msg, "orientation_covariance")
    try:
        first = float(np.asarray(covariance, dtype=np.float64).reshape(-1)[0])
    except (TypeError, ValueError, IndexError) as err:
        raise TransformError(f"Imu orientation_covariance is not a 9-vector: {covariance!r}") from err
    if first == -1.0:
        raise TransformError("Imu has no orientation estimate (orientation_covariance[0] == -1)")
    return _rotation(_get(imu_msg, "orientation"))
