"""ColourisationStage: the ground correction used for the camera is the one at the image stamp."""

from __future__ import annotations

import math

import numpy as np
import pytest

from weedseg_ros.core.colourise import ColouriserConfig
from weedseg_ros.core.ground_fit import footprint_from_base
from weedseg_ros.core.stages.colourisation import ColourisationStage, ColourisationWaitConfig, SyncConfig
from weedseg_ros.core.stages.odometry import OdometryConfig
from weedseg_ros.core.transforms import invert_transform, make_transform, rotation_from_rpy
from weedseg_ros.errors import InputRejected

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
T_BASE_CAM = make_transform(rotation_from_rpy(-math.pi / 2 - 1.1, 0.0, -math.pi / 2), np.array([0.9, 0.0, 1.0]))


def stage(offset: float = 0.05) -> ColourisationStage:
    def unused(item):  # the tests never colour a set
        raise AssertionError("decode called")

    return ColourisationStage(
        ColouriserConfig(), SyncConfig(), OdometryConfig(), ColourisationWaitConfig(ground_time_offset=offset),
        T_BASE_CAM, decode_cloud=unused, decode_image=unused, decode_camera=unused,
    )


def planar(x: float, yaw: float) -> np.ndarray:
    return make_transform(rotation_from_rpy(0.0, 0.0, yaw), np.array([x, 0.1, 0.0]))


def test_no_ground_yet_is_refused():
    s = stage()
    s.add_odometry(T0, planar(0.0, 0.0))
    with pytest.raises(InputRejected) as info:
        s.camera_pose(T0)
    assert info.value.reason == "no_ground_pose"


def test_correction_interpolated_at_the_middle_of_the_sweeps():
    s = stage(offset=0.05)
    G0 = footprint_from_base(0.010, -0.004, -0.020)
    G1 = footprint_from_base(0.002, 0.006, -0.010)
    G2 = footprint_from_base(-0.030, 0.020, 0.030)
    s.add_ground(T0, G0)
    s.add_ground(T0 + NS // 10, G1)
    s.add_ground(T0 + NS // 5, G2)  # the next scan (a set completes only once it is in): not the image's
    # Image 80 ms after the first scan stamp = 30 ms after the middle of sweep 0, 3/10 of the way to sweep 1's.
    G = s.ground_at(T0 + 80_000_000)
    np.testing.assert_allclose(G[2, 3], -0.020 + 0.3 * 0.010, atol=1e-12)
    from weedseg_ros.core.transforms import rpy_from_rotation

    roll, pitch, yaw = rpy_from_rotation(G[:3, :3])
    assert roll == pytest.approx(0.010 - 0.3 * 0.008, abs=1e-5)
    assert pitch == pytest.approx(-0.004 + 0.3 * 0.010, abs=1e-5)
    assert yaw == pytest.approx(0.0, abs=1e-4)  # slerp of two yaw-free tilts: yaw of second order only
    # Exactly at a sweep's middle: that scan's correction; not the newest one.
    np.testing.assert_allclose(s.ground_at(T0 + 150_000_000), G1, atol=1e-12)
    assert not np.allclose(s.ground_at(T0 + 150_000_000), s.T_footprint_base)
    # Held before the oldest and beyond the newest.
    np.testing.assert_allclose(s.ground_at(T0), G0, atol=1e-12)
    np.testing.assert_allclose(s.ground_at(T0 + NS), G2, atol=1e-12)


def test_offset_zero_uses_scan_stamps():
    s = stage(offset=0.0)
    G0 = footprint_from_base(0.0, 0.0, 0.0)
    G1 = footprint_from_base(0.0, 0.0, 0.1)
    s.add_ground(T0, G0)
    s.add_ground(T0 + NS // 10, G1)
    assert s.ground_at(T0 + 25_000_000)[2, 3] == pytest.approx(0.025)


def test_camera_pose_composes_odometry_ground_and_calibration_at_the_image_stamp():
    s = stage(offset=0.05)
    for k in range(11):
        s.add_odometry(T0 + k * NS // 50, planar(0.4 * k / 50, 0.01 * k))
    G0 = footprint_from_base(0.01, 0.02, -0.01)
    G1 = footprint_from_base(-0.01, 0.00, 0.01)
    s.add_ground(T0, G0)
    s.add_ground(T0 + NS // 10, G1)
    s.add_ground(T0 + NS // 5, footprint_from_base(0.05, 0.05, 0.05))
    image = T0 + 113_000_000
    expected = invert_transform(s.history.at(image) @ s.ground_at(image) @ T_BASE_CAM)
    np.testing.assert_allclose(s.camera_pose(image), expected, atol=1e-12)
    # The correction is G1's nearly (63 ms past the middle of sweep 0 -> 0.63 of the way from G0 to G1).
    assert s.ground_at(image)[2, 3] == pytest.approx(-0.01 + 0.63 * 0.02, abs=1e-9)


def test_late_duplicate_and_clock_jump():
    s = stage()
    G = [footprint_from_base(0.0, 0.0, z) for z in (0.01, 0.02, 0.03, 0.04)]
    s.add_ground(T0 + NS, G[0])
    s.add_ground(T0 + NS + NS // 10, G[1])
    with pytest.raises(InputRejected) as late:  # older than the newest: refused, the history kept
        s.add_ground(T0 + NS + NS // 20, G[2])
    assert late.value.reason == "out_of_order"
    assert [stamp for stamp, _ in s.grounds] == [T0 + NS, T0 + NS + NS // 10]
    s.add_ground(T0 + NS + NS // 10, G[2])  # same stamp: replaces
    np.testing.assert_allclose(s.T_footprint_base, G[2])
    s.add_ground(T0, G[3])  # a clock jump back (bag loop): the history restarts
    assert [stamp for stamp, _ in s.grounds] == [T0]
    np.testing.assert_allclose(s.ground_at(T0 + 5 * NS), G[3])


def test_history_is_bounded():
    s = ColourisationStage(
        ColouriserConfig(), SyncConfig(), OdometryConfig(), ColourisationWaitConfig(ground_history_size=3),
        T_BASE_CAM, decode_cloud=None, decode_image=None, decode_camera=None,
    )
    for k in range(10):
        s.add_ground(T0 + k * NS // 10, footprint_from_base(0.0, 0.0, 0.01 * k))
    assert len(s.grounds) == 3
    assert s.grounds[0][0] == T0 + 7 * NS // 10
