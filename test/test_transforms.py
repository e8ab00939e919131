"""Tests of weedseg_ros.core.transforms against scipy's Rotation and hand-checked REP-103 cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from weedseg_ros.core.transforms import (
    check_transform,
    extrinsic_from_xyzrpy,
    interpolate_points,
    interpolate_transform,
    invert_transform,
    make_transform,
    planar_transform,
    quaternion_to_rotation,
    rotation_angle,
    rotation_from_rpy,
    rotation_to_quaternion,
    rpy_from_rotation,
    yaw_from_rotation,
)
from weedseg_ros.errors import ConfigError, TransformError


def _random_rpy(rng: np.random.Generator, n: int) -> np.ndarray:
    angles = rng.uniform(-np.pi, np.pi, (n, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, n)
    return angles


def test_rpy_matches_fixed_axis_xyz_convention() -> None:
    angles = _random_rpy(np.random.default_rng(1), 500)
    R = rotation_from_rpy(angles[:, 0], angles[:, 1], angles[:, 2])
    # scipy lower-case 'xyz' = extrinsic (fixed) axes x then y then z = Rz @ Ry @ Rx.
    np.testing.assert_allclose(R, Rotation.from_euler("xyz", angles).as_matrix(), atol=1e-12)
    roll, pitch, yaw = rpy_from_rotation(R)
    np.testing.assert_allclose(np.stack([roll, pitch, yaw], 1), angles, atol=1e-9)


def test_rpy_hand_checked_axes() -> None:
    # yaw +90 deg turns the x axis into y (REP-103: counter-clockwise seen from above).
    np.testing.assert_allclose(rotation_from_rpy(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    # pitch +90 deg turns x into -z (nose down), roll +90 deg turns y into z.
    np.testing.assert_allclose(rotation_from_rpy(0, np.pi / 2, 0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(rotation_from_rpy(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    single = rpy_from_rotation(rotation_from_rpy(0.1, -0.2, 0.3))
    assert all(isinstance(v, float) for v in single)
    np.testing.assert_allclose(single, (0.1, -0.2, 0.3), atol=1e-12)


@pytest.mark.parametrize("pitch", [np.pi / 2, -np.pi / 2])
def test_gimbal_lock_gives_same_rotation(pitch: float) -> None:
    R = rotation_from_rpy(0.4, pitch, -0.7)
    roll, p, yaw = rpy_from_rotation(R)
    assert roll == 0.0
    np.testing.assert_allclose(rotation_from_rpy(roll, p, yaw), R, atol=1e-9)


def test_quaternion_round_trip_against_scipy() -> None:
    rng = np.random.default_rng(2)
    quats = rng.normal(size=(1000, 4))
    R = quaternion_to_rotation(*(3.0 * quats).T)  # unnormalised input is normalised
    np.testing.assert_allclose(R, Rotation.from_quat(quats).as_matrix(), atol=1e-12)
    q = rotation_to_quaternion(R)
    expected = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    expected *= np.sign(expected[:, 3:4])
    np.testing.assert_allclose(q, expected, atol=1e-12)
    assert np.all(q[:, 3] >= 0)


def test_quaternion_near_180_degrees_is_accurate() -> None:
    for axis in np.eye(3):
        R = Rotation.from_rotvec(axis * (np.pi - 1e-10)).as_matrix()
        q = rotation_to_quaternion(R)
        np.testing.assert_allclose(quaternion_to_rotation(*q), R, atol=1e-12)
        assert rotation_angle(R) == pytest.approx(np.pi, abs=1e-8)


@pytest.mark.parametrize(
    "quat", [(0, 0, 0, 0), (1e-12, 0, 0, 0), (np.nan, 0, 0, 1), (0, np.inf, 0, 1)]
)
def test_bad_quaternion_raises(quat: tuple) -> None:
    with pytest.raises(TransformError):
        quaternion_to_rotation(*quat)


def test_make_invert_transform() -> None:
    rng = np.random.default_rng(3)
    angles = _random_rpy(rng, 50)
    T = make_transform(rotation_from_rpy(*angles.T), rng.normal(size=(50, 3)))
    assert T.shape == (50, 4, 4)
    np.testing.assert_allclose(invert_transform(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(invert_transform(T[7]), np.linalg.inv(T[7]), atol=1e-12)
    check_transform(T)
    with pytest.raises(TransformError):
        check_transform(np.diag([1.0, 1.0, 2.0, 1.0]))
    with pytest.raises(TransformError):
        check_transform(np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(TransformError):
        make_transform(np.eye(3), [0, 0])
    with pytest.raises(TransformError):
        invert_transform(np.full((4, 4), np.nan))
    with pytest.raises(TransformError):
        make_transform(np.eye(2), [0, 0, 0])


def test_extrinsic_from_xyzrpy() -> None:
    T = extrinsic_from_xyzrpy([1.0, -2.0, 0.5, 0.0, 0.0, np.pi / 2])
    # A point 1 m ahead of the child frame is 1 m to the parent's +y, offset by the translation.
    np.testing.assert_allclose(T @ [1, 0, 0, 1], [1.0, -1.0, 0.5, 1.0], atol=1e-12)
    for bad in ([1, 2, 3], [1, 2, 3, 4, 5, 6, 7], [0, 0, 0, 0, np.nan, 0], ["a"] * 6, [[0] * 6]):
        with pytest.raises(ConfigError):
            extrinsic_from_xyzrpy(bad)


def test_interpolation_matches_scipy_slerp() -> None:
    rng = np.random.default_rng(4)
    r0, r1 = Rotation.from_quat(rng.normal(size=4)), Rotation.from_quat(rng.normal(size=4))
    T0 = make_transform(r0.as_matrix(), [0.0, 1.0, 2.0])
    T1 = make_transform(r1.as_matrix(), [4.0, -1.0, 2.0])
    alphas = np.linspace(0.0, 1.0, 41)
    Ti = interpolate_transform(T0, T1, alphas)
    expected = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))(alphas).as_matrix()
    np.testing.assert_allclose(Ti[:, :3, :3], expected, atol=1e-10)
    np.testing.assert_allclose(Ti[:, :3, 3], [[4 * a, 1 - 2 * a, 2] for a in alphas], atol=1e-12)
    np.testing.assert_allclose(interpolate_transform(T0, T1, 0.0), T0, atol=1e-12)
    np.testing.assert_allclose(interpolate_transform(T0, T1, 1.0), T1, atol=1e-12)
    assert interpolate_transform(T0, T0, 0.3) == pytest.approx(T0)
    with pytest.raises(TransformError):
        interpolate_transform(T0, T1, np.nan)


@pytest.mark.parametrize("turn", [np.pi, 0.2, 0.0])  # up to 180 degrees between a pair's poses, or none
def test_interpolate_points_applies_the_interpolated_transforms(turn: float) -> None:
    rng = np.random.default_rng(int(turn * 10))
    rotations = Rotation.random(5, random_state=1)
    T0 = make_transform(rotations.as_matrix(), rng.uniform(-9, 9, (5, 3)))
    T1 = make_transform((rotations * Rotation.from_rotvec(rng.normal(size=(5, 3)) * turn / 2)).as_matrix(),
                        rng.uniform(-9, 9, (5, 3)))
    pair, alpha = rng.integers(0, 5, 5000), rng.uniform(-0.2, 1.2, 5000)
    points, anchor = rng.uniform(-40, 40, (5000, 3)), extrinsic_from_xyzrpy([1, 2, 3, 0.3, -0.2, 2.0])
    poses = anchor @ interpolate_transform(T0[pair], T1[pair], alpha)
    expected = np.einsum("nij,nj->ni", poses[:, :3, :3], points) + poses[:, :3, 3]
    np.testing.assert_allclose(interpolate_points(T0, T1, pair, alpha, points, anchor), expected, rtol=0, atol=1e-10)
    assert interpolate_points(T0, T1, pair[:0], alpha[:0], points[:0]).shape == (0, 3)
    for bad in ((T0, T1[:4], pair, alpha, points), (T0, T1, pair + 1, alpha, points),
                (T0, T1, pair, alpha[:10], points), (T0, T1, pair * 1.0, alpha, points),
                (T0, T1, pair, np.full_like(alpha, np.nan), points)):
        with pytest.raises(TransformError):
            interpolate_points(*bad)


def test_interpolation_takes_short_way_round() -> None:
    T0 = planar_transform(0.0, 0.0, np.radians(170))
    T1 = planar_transform(0.0, 0.0, np.radians(-170))
    mid = interpolate_transform(T0, T1, 0.5)
    assert abs(abs(yaw_from_rotation(mid[:3, :3])) - np.pi) < 1e-9


def test_planar_and_yaw() -> None:
    T = planar_transform(1.0, 2.0, 0.5)
    assert yaw_from_rotation(T[:3, :3]) == pytest.approx(0.5)
    np.testing.assert_allclose(T[:3, 3], [1, 2, 0])
    yaws = yaw_from_rotation(rotation_from_rpy(0.2, 0.1, np.array([-3.0, 0.0, 3.0])))
    np.testing.assert_allclose(yaws, [-3.0, 0.0, 3.0], atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-np.pi, np.pi), st.floats(-1.55, 1.55), st.floats(-np.pi, np.pi),
    st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3),
)
def test_property_round_trips(roll: float, pitch: float, yaw: float, x: float, y: float, z: float) -> None:
    T = extrinsic_from_xyzrpy([x, y, z, roll, pitch, yaw])
    R = T[:3, :3]
    np.testing.assert_allclose(rotation_from_rpy(*rpy_from_rotation(R)), R, atol=1e-9)
    np.testing.assert_allclose(quaternion_to_rotation(*rotation_to_quaternion(R)), R, atol=1e-12)
    np.testing.assert_allclose(invert_transform(T) @ T, np.eye(4), atol=1e-9)


# ---------------------------------------------------------------- geometry messages

def test_pose_and_transform_messages_round_trip() -> None:
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    from weedseg_ros.msgs.geometry import matrix_to_pose, matrix_to_transform, pose_to_matrix, transform_to_matrix

    T = extrinsic_from_xyzrpy([1.5, -0.25, 0.8, 0.1, -0.3, 2.9])
    pose = matrix_to_pose(T)
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w])
    assert abs(np.dot(q, Rotation.from_matrix(T[:3, :3]).as_quat())) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(pose_to_matrix(pose), T, atol=1e-12)
    stamped = PoseStamped()
    stamped.pose = pose
    np.testing.assert_allclose(pose_to_matrix(stamped), T, atol=1e-12)
    with_cov = PoseWithCovarianceStamped()
    with_cov.pose.pose = pose
    np.testing.assert_allclose(pose_to_matrix(with_cov), T, atol=1e-12)
    tf = TransformStamped()
    tf.transform = matrix_to_transform(T)
    np.testing.assert_allclose(transform_to_matrix(tf), T, atol=1e-12)
    duck = get_typestore(Stores.ROS2_JAZZY).deserialize_cdr(serialize_message(tf), "geometry_msgs/msg/TransformStamped")
    np.testing.assert_allclose(transform_to_matrix(duck), T, atol=1e-12)
    with pytest.raises(TransformError):
        matrix_to_pose(np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(TransformError):
        matrix_to_pose(np.stack([T, T]))


def test_unnormalised_and_bad_quaternions_in_messages() -> None:
    from geometry_msgs.msg import Pose

    from weedseg_ros.msgs.geometry import pose_to_matrix

    pose = Pose()
    pose.orientation.z, pose.orientation.w = 2.0, 2.0  # 90 deg yaw, norm 2.83
    np.testing.assert_allclose(pose_to_matrix(pose)[:3, :3], rotation_from_rpy(0, 0, np.pi / 2), atol=1e-12)
    pose.orientation.w = pose.orientation.z = 0.0
    with pytest.raises(TransformError):
        pose_to_matrix(pose)  # the all-zero default quaternion is not a rotation
    pose.orientation.w = 1.0
    pose.position.x = float("nan")
    with pytest.raises(TransformError):
        pose_to_matrix(pose)
    with pytest.raises(TransformError):
        pose_to_matrix(object())


def test_odometry_and_imu() -> None:
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu

    from weedseg_ros.errors import StampError
    from weedseg_ros.msgs.geometry import imu_to_rotation, matrix_to_pose, odometry_to_matrix
    from weedseg_ros.msgs.time import ns_to_stamp

    odom = Odometry()
    odom.header.stamp = ns_to_stamp(1_700_000_000_500_000_000)
    T = planar_transform(3.0, -1.0, 0.7)
    odom.pose.pose = matrix_to_pose(T)
    stamp_ns, T_odom_base = odometry_to_matrix(odom)
    assert stamp_ns == 1_700_000_000_500_000_000
    np.testing.assert_allclose(T_odom_base, T, atol=1e-12)

    class BadStamp:
        sec, nanosec = 1, 2_000_000_000

    class Header:
        stamp = BadStamp()

    class DuckOdom:
        header = Header()
        pose = odom.pose

    with pytest.raises(StampError):
        odometry_to_matrix(DuckOdom())

    imu = Imu()
    R = rotation_from_rpy(0.05, -0.02, 1.0)
    imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = rotation_to_quaternion(R)
    np.testing.assert_allclose(imu_to_rotation(imu), R, atol=1e-12)
    imu.orientation_covariance[0] = -1.0
    with pytest.raises(TransformError):
        imu_to_rotation(imu)


def test_huge_quaternion_components_do_not_overflow() -> None:
    R = quaternion_to_rotation(1e308, 0.0, 0.0, 1e308)
    np.testing.assert_allclose(R, rotation_from_rpy(np.pi / 2, 0, 0), atol=1e-12)


_ANGLES = st.floats(-3.2, 3.2, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(rpy0=st.tuples(_ANGLES, _ANGLES, _ANGLES), rpy1=st.tuples(_ANGLES, _ANGLES, _ANGLES),
       scale=st.sampled_from([1.0, 1e-3, 1e-7, 0.0]), alpha=st.floats(-0.2, 1.2, allow_nan=False))
def test_one_pair_interpolation_equals_the_vectorised_path(rpy0, rpy1, scale, alpha) -> None:
    R0 = rotation_from_rpy(*rpy0)
    R1 = R0 @ rotation_from_rpy(*(scale * np.asarray(rpy1)))  # large, small, tiny and no relative rotation
    A, B = make_transform(R0, [1.0, -2.0, 0.5]), make_transform(R1, [1.5, -2.5, 0.25])
    one = interpolate_transform(A, B, alpha)
    stacked = interpolate_transform(A[None], B[None], np.array([alpha]))[0]
    np.testing.assert_allclose(one, stacked, atol=1e-12)


@settings(max_examples=300, deadline=None)
@given(q=st.tuples(*[st.floats(-2.0, 2.0, allow_nan=False)] * 4), rpy=st.tuples(_ANGLES, _ANGLES, _ANGLES),
       scale=st.sampled_from([1.0, 1e-4, 1e-8]), xy=st.tuples(st.floats(-50, 50), st.floats(-50, 50)))
def test_scalar_paths_equal_the_vectorised_ones(q, rpy, scale, xy) -> None:
    """quaternion_to_rotation of Python floats, rotation_angle of one matrix and planar_transform of numbers
    take scalar arithmetic; they must give what the same functions give for a stack of one."""
    if max(abs(c) for c in q) >= 1e-3:
        np.testing.assert_allclose(quaternion_to_rotation(*q), quaternion_to_rotation(*(np.array([c]) for c in q))[0],
                                   atol=1e-12)
    R = rotation_from_rpy(*(scale * np.asarray(rpy)))
    assert isinstance(rotation_angle(R), float)
    assert abs(rotation_angle(R) - rotation_angle(R[None])[0]) < 1e-12
    x, y = xy
    np.testing.assert_allclose(planar_transform(x, y, rpy[2]),
                               planar_transform(np.array([x]), np.array([y]), np.array([rpy[2]]))[0], atol=1e-12)


def test_scalar_paths_refuse_what_the_vectorised_ones_refuse() -> None:
    with pytest.raises(TransformError):
        quaternion_to_rotation(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(TransformError):
        quaternion_to_rotation(float("nan"), 0.0, 0.0, 1.0)
    with pytest.raises(TransformError):
        planar_transform(float("inf"), 0.0, 0.0)
