"""Tests of weedseg_ros.core.ground: plane/line recovery of a known roll/pitch/z, rejection, smoothing, IMU."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_ground_scene import LINE_MOUNT, MOUNT, NOMINAL_HEIGHT, T_footprint_lidar, boxwood_rows, line_scan, vlp16_scan

from weedseg_ros.core import cloud as cloudlib
from weedseg_ros.core.config import replace
from weedseg_ros.core.ground import REASON_FUSED, REASON_IMU, REASON_NOMINAL, REASON_OK, GroundConfig, PoseCorrector
from weedseg_ros.core.ground_fit import (
    MIN_HEIGHT_SLOPE,
    fit_plane,
    footprint_from_base,
    height_for_zero_pitch,
    nominal_height_slope,
    normal_from_roll_pitch,
    roll_pitch_from_line,
    roll_pitch_from_normal,
)
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy
from weedseg_ros.errors import ConfigError, InputRejected, MessageFormatError, PointCloudFormatError, StampError

DEG = math.pi / 180
CONFIG_3D = GroundConfig(lidar_to_base=MOUNT, nominal_height=NOMINAL_HEIGHT)
CONFIG_LINE = GroundConfig(sensor="linescan", lidar_to_base=LINE_MOUNT, nominal_height=NOMINAL_HEIGHT,
                           min_inliers=30)
POSES = [(0.0, 0.0, 0.30), (4 * DEG, -3 * DEG, 0.36), (-5 * DEG, 5 * DEG, 0.22), (2 * DEG, 6 * DEG, 0.28)]


def _dense_rows(seed: int) -> np.ndarray:
    """Five boxwood rows 0.9 m apart: plants return most of the points within the fit range."""
    return boxwood_rows(np.random.default_rng(seed), rows=(-1.8, -0.9, 0.0, 0.9, 1.8), spacing=0.75)


def test_normal_roll_pitch_and_footprint_transform_agree() -> None:
    rng = np.random.default_rng(0)
    roll, pitch = rng.uniform(-0.5, 0.5, (2, 200))
    n = normal_from_roll_pitch(roll, pitch)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    back = roll_pitch_from_normal(n)
    np.testing.assert_allclose(back[0], roll, atol=1e-12)
    np.testing.assert_allclose(back[1], pitch, atol=1e-12)
    # A ground point p_b satisfies n . p_b + z = 0 exactly when T_footprint_base maps it to z = 0.
    T = footprint_from_base(0.1, -0.2, 0.4)
    ground_fp = np.array([[1.0, 2.0, 0.0], [-3.0, 0.5, 0.0]])
    ground_b = (ground_fp - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(ground_b @ normal_from_roll_pitch(0.1, -0.2) + 0.4, 0.0, atol=1e-12)


@pytest.mark.parametrize("method", ["ransac", "mlesac"])
def test_plane_recovery_with_plants_nan_and_noise(method: str) -> None:
    corrector = PoseCorrector(replace(CONFIG_3D, method=method))
    for i, (roll, pitch, z) in enumerate(POSES):
        cloud = vlp16_scan(roll, pitch, z, seed=i, spheres=_dense_rows(i), noise=0.01)
        assert np.isnan(cloud["x"]).mean() > 0.3  # organized with many no-returns
        levelled, est = corrector.process(cloud, (i + 1) * 100_000_000)
        assert est.accepted and est.reason == REASON_OK
        assert abs(est.roll - roll) < 0.1 * DEG and abs(est.pitch - pitch) < 0.1 * DEG
        assert abs(est.z - z) < 0.005
        near = np.hypot(levelled["x"], levelled["y"]) < CONFIG_3D.max_range
        plants = levelled["z"][near] > 0.05
        assert plants.mean() > 0.5  # the crop covers most of the view, yet the ground wins
        np.testing.assert_allclose(est.T_footprint_base, footprint_from_base(roll, pitch, z), atol=0.005)
    assert corrector.stats == {"scans": 4, "accepted": 4, "ok": 4}


def test_levelled_cloud_keeps_fields_drops_nan_and_puts_ground_at_zero() -> None:
    cloud = vlp16_scan(3 * DEG, 2 * DEG, 0.33, seed=5)
    raw = PoseCorrector(CONFIG_3D).process(cloud, 1)[0]
    corrector = PoseCorrector(replace(CONFIG_3D, range_smoothing_window=4))
    levelled, est = corrector.process(cloud, 1)
    finite = np.isfinite(cloud["x"])
    assert levelled.shape == raw.shape == (int(finite.sum()),) and levelled.dtype == cloud.dtype
    for name in ("intensity", "ring", "time"):
        np.testing.assert_array_equal(levelled[name], cloud[name][finite])
    # The points levelled are the range-smoothed ones (the raw ones with the smoothing off, the default).
    smoothed = corrector.smooth_ranges(cloud)
    assert not np.allclose(raw["x"], levelled["x"], atol=1e-4)
    points = np.stack([smoothed[n][finite] for n in "xyz"], 1).astype(np.float64)
    expected = points @ est.T_footprint_lidar[:3, :3].T + est.T_footprint_lidar[:3, 3]
    np.testing.assert_allclose(np.stack([levelled[n] for n in "xyz"], 1), expected, atol=1e-4)
    ground = np.abs(levelled["z"]) < 0.05
    assert ground.sum() > 3000 and np.abs(levelled["z"][ground]).mean() < 0.01
    np.testing.assert_allclose(est.T_footprint_lidar, est.T_footprint_base @ extrinsic_from_xyzrpy(MOUNT))


def test_nominal_until_first_good_then_last_good_is_kept_on_rejection() -> None:
    corrector = PoseCorrector(CONFIG_3D)
    empty = vlp16_scan(0.0, 0.0, 0.3, seed=1)
    empty["x"] = np.nan
    _, first = corrector.process(empty, 1)
    assert not first.accepted and first.reason == REASON_NOMINAL and "too few points" in first.detail
    assert (first.roll, first.pitch, first.z) == (0.0, 0.0, NOMINAL_HEIGHT)
    _, good = corrector.process(vlp16_scan(3 * DEG, -2 * DEG, 0.32, seed=2), 2)
    assert good.accepted
    # A ground tilted beyond max_roll (0.2 rad): no plausible plane fits it all, and the planes that cut it in a
    # strip leave many points below the ground or have a narrow support: the last good estimate is reused.
    levelled, bad = corrector.process(vlp16_scan(20 * DEG, 15 * DEG, 0.3, seed=3), 3)
    assert not bad.accepted and bad.reason in {"no plausible plane", "points below ground", "narrow support"}
    assert (bad.roll, bad.pitch, bad.z) == (good.roll, good.pitch, good.z)
    np.testing.assert_array_equal(bad.T_footprint_lidar, good.T_footprint_lidar)
    assert levelled.size > 0
    # A ground 0.3 m too low is implausible (height band 0.15 m) as well.
    _, low = corrector.process(vlp16_scan(0.0, 0.0, 0.6, seed=4), 4)
    assert not low.accepted and low.z == good.z
    assert corrector.stats["accepted"] == 1 and corrector.stats["rejected"] == 3
    assert corrector.stats["nominal"] == 1 and corrector.stats[bad.reason] >= 1


@pytest.mark.parametrize("roll_deg, pitch_deg", [(17, 0), (20, 0), (25, 0), (20, 15), (30, 15), (40, 15)])
def test_strongly_tilted_ground_is_never_accepted(roll_deg: float, pitch_deg: float) -> None:
    corrector = PoseCorrector(CONFIG_3D)
    assert corrector.process(vlp16_scan(0.05, 0.0, 0.3, seed=0), 1)[1].accepted
    _, est = corrector.process(vlp16_scan(roll_deg * DEG, pitch_deg * DEG, 0.3, seed=3), 2)
    assert not est.accepted and est.roll == pytest.approx(0.05, abs=0.002)


def test_acceptance_thresholds_reject_with_their_reason() -> None:
    cloud = vlp16_scan(0.0, 0.0, 0.3, seed=6)
    _, est = PoseCorrector(replace(CONFIG_3D, min_inlier_fraction=0.999)).process(cloud, 1)
    assert est.reason == REASON_NOMINAL and "low inlier fraction" in est.detail
    _, est = PoseCorrector(replace(CONFIG_3D, min_inliers=10_000_000)).process(cloud, 1)
    assert est.reason == REASON_NOMINAL and "too few" in est.detail


def test_exponential_smoothing() -> None:
    corrector = PoseCorrector(replace(CONFIG_3D, smoothing=0.75))
    _, first = corrector.process(vlp16_scan(0.0, 0.0, 0.30, seed=7), 1)
    _, second = corrector.process(vlp16_scan(4 * DEG, -4 * DEG, 0.34, seed=8), 2)
    assert first.roll == pytest.approx(first.measured[0])
    for value, old, new in zip((second.roll, second.pitch, second.z), (first.roll, first.pitch, first.z),
                               second.measured):
        assert value == pytest.approx(0.75 * old + 0.25 * new, abs=1e-12)
    assert second.roll == pytest.approx(1 * DEG, abs=0.05 * DEG)


def test_fit_is_deterministic_for_a_seed() -> None:
    cloud = vlp16_scan(1 * DEG, 1 * DEG, 0.3, seed=9)
    a = PoseCorrector(CONFIG_3D).process(cloud, 1)[1]
    b = PoseCorrector(CONFIG_3D).process(cloud, 1)[1]
    assert (a.roll, a.pitch, a.z, a.inlier_count) == (b.roll, b.pitch, b.z, b.inlier_count)


def test_fit_plane_prefers_plausible_planes_over_a_larger_raised_one() -> None:
    rng = np.random.default_rng(3)
    ground = np.column_stack([rng.uniform(0, 8, 800), rng.uniform(-3, 3, 800), np.full(800, -0.3)])
    bench = np.column_stack([rng.uniform(0, 8, 3000), rng.uniform(-3, 3, 3000), np.full(3000, 0.25)])
    points = np.concatenate([ground, bench]) + rng.normal(0, 0.005, (3800, 3))
    fit = fit_plane(points, CONFIG_3D, np.random.default_rng(0))
    assert fit is not None and fit.offset == pytest.approx(0.3, abs=0.005)  # not the denser plane at 0.55 m
    assert fit.inliers[:800].mean() > 0.95 and fit.inliers[800:].mean() < 0.01


def _analytic_line(roll: np.ndarray, pitch: np.ndarray, h: np.ndarray, T_base_lidar: np.ndarray):
    """Exact ground line (unit normal, offset) in the scan plane for base_link at roll/pitch/h."""
    n = normal_from_roll_pitch(roll, pitch)
    R, t = T_base_lidar[:3, :3], T_base_lidar[:3, 3]
    m = n @ R  # R^T n per row
    height_lidar = n @ t + h
    s = np.hypot(m[:, 0], m[:, 1])
    return m[:, :2] / s[:, None], height_lidar / s


def test_roll_pitch_from_line_inverts_the_geometry() -> None:
    rng = np.random.default_rng(11)
    T = extrinsic_from_xyzrpy(LINE_MOUNT)
    roll, pitch = rng.uniform(-0.15, 0.15, (2, 500))
    h = rng.uniform(0.2, 0.4, 500)
    normal, offset = _analytic_line(roll, pitch, h, T)
    flip = rng.random(500) < 0.5  # the sign of a fitted line normal is arbitrary
    normal[flip], offset[flip] = -normal[flip], -offset[flip]
    r, p, valid = roll_pitch_from_line(normal, offset, h, T)
    assert valid.all()
    np.testing.assert_allclose(r, roll, atol=1e-9)
    np.testing.assert_allclose(p, pitch, atol=1e-9)
    # A wrong height shifts pitch (not identifiable together with it) but hardly roll.
    r2, p2, _ = roll_pitch_from_line(normal, offset, h + 0.02, T)
    assert np.abs(p2 - pitch).mean() > 0.1 * DEG and np.abs(r2 - roll).max() < 0.3 * DEG
    _, _, impossible = roll_pitch_from_line(normal[:1], offset[:1], 100.0, T)
    assert not impossible.any()


def test_line_scan_recovers_roll_and_pitch_with_height_from_the_long_run_average() -> None:
    corrector = PoseCorrector(CONFIG_LINE)
    rng = np.random.default_rng(2)
    true_z = 0.34  # robot in a furrow: 4 cm higher than nominal, learnt from the average
    errors = []
    for i in range(120):
        roll, pitch = rng.normal(0.0, 2 * DEG, 2)
        _, est = corrector.process(line_scan(roll, pitch, true_z, seed=i), i + 1)
        assert est.accepted
        if i >= 60:
            errors.append((est.roll - roll, est.pitch - pitch))
    errors = np.array(errors)
    assert corrector.average_height == pytest.approx(true_z, abs=0.008)
    assert np.sqrt((errors[:, 0] ** 2).mean()) < 0.05 * DEG
    assert np.sqrt((errors[:, 1] ** 2).mean()) < 0.25 * DEG
    levelled, est = corrector.process(line_scan(0.0, 0.0, true_z, seed=500), 1000)
    assert set(levelled.dtype.names) == {"x", "y", "z", "intensity", "range", "time"}
    ground = np.abs(levelled["z"]) < 0.05
    assert ground.mean() > 0.5 and np.abs(levelled["z"][ground]).mean() < 0.02


def test_height_for_zero_pitch_and_its_slope() -> None:
    T = extrinsic_from_xyzrpy(LINE_MOUNT)
    normal, offset = _analytic_line(np.array([0.01]), np.array([0.03]), np.array([0.3]), T)
    h, k = height_for_zero_pitch(normal[0], float(offset[0]), T, 0.3)
    assert float(roll_pitch_from_line(normal[0], float(offset[0]), h, T)[1]) == pytest.approx(0.0, abs=1e-9)
    # pitch_t(h) ~ pitch_true + k (h - h_true): the zero-pitch height sits pitch_true / k below h_true
    assert h == pytest.approx(0.3 - 0.03 / k, abs=2e-3)
    normal, offset = _analytic_line(np.array([0.0]), np.array([0.0]), np.array([0.3]), T)
    assert height_for_zero_pitch(normal[0], float(offset[0]), T, 0.25)[0] == pytest.approx(0.3, abs=1e-9)


def test_line_scan_at_known_height_is_accurate() -> None:
    corrector = PoseCorrector(CONFIG_LINE)
    for i in range(30):  # fill the height average at the level pose
        corrector.process(line_scan(0.0, 0.0, NOMINAL_HEIGHT, seed=i, noise=0.002), i + 1)
    for k, (roll, pitch) in enumerate([(3 * DEG, 0.0), (0.0, -3 * DEG), (-4 * DEG, 2 * DEG)]):
        _, est = corrector.process(line_scan(roll, pitch, NOMINAL_HEIGHT, seed=100 + k, noise=0.002), 100 + k)
        assert abs(est.roll - roll) < 0.15 * DEG and abs(est.pitch - pitch) < 0.3 * DEG


def test_imu_replace_and_fuse_modes() -> None:
    cloud = vlp16_scan(2 * DEG, -1 * DEG, 0.31, seed=12)
    stamp = 5_000_000_000
    replace_mode = PoseCorrector(replace(CONFIG_3D, imu_mode="replace"))
    replace_mode.update_imu(stamp - 20_000_000, 0.01, 0.02)
    _, est = replace_mode.process(cloud, stamp)
    assert est.reason == REASON_IMU and (est.roll, est.pitch) == (0.01, 0.02)
    assert est.z == pytest.approx(0.31, abs=0.005)
    fuse_mode = PoseCorrector(replace(CONFIG_3D, imu_mode="fuse", imu_weight=0.25))
    fuse_mode.update_imu(stamp + 10_000_000, 0.01, 0.02)
    _, fused = fuse_mode.process(cloud, stamp)
    assert fused.reason == REASON_FUSED
    assert fused.roll == pytest.approx(0.25 * 0.01 + 0.75 * fused.measured[0], abs=1e-12)
    assert fused.pitch == pytest.approx(0.25 * 0.02 + 0.75 * fused.measured[1], abs=1e-12)
    # A stale IMU sample (older than imu_max_age) is ignored; mode 'none' ignores the IMU altogether.
    stale = PoseCorrector(replace(CONFIG_3D, imu_mode="replace"))
    stale.update_imu(stamp - 500_000_000, 0.01, 0.02)
    assert stale.process(cloud, stamp)[1].reason == REASON_OK
    ignore = PoseCorrector(CONFIG_3D)
    ignore.update_imu(stamp, 0.01, 0.02)
    assert ignore.process(cloud, stamp)[1].reason == REASON_OK
    with pytest.raises(MessageFormatError):
        ignore.update_imu(stamp, math.nan, 0.0)
    with pytest.raises(StampError):
        ignore.update_imu(-1, 0.0, 0.0)


def test_imu_disorder_is_refused_a_loop_restarts_and_a_scan_clock_jump_keeps_the_new_samples() -> None:
    corrector = PoseCorrector(replace(CONFIG_3D, imu_mode="replace"))
    for k in range(5):
        corrector.update_imu(10_000_000_000 + k * 10_000_000, 0.01, 0.02)
    corrector.update_imu(10_040_000_000, 0.015, 0.025)  # a repeated stamp (a driver stamping a batch) is kept ...
    _, est = corrector.process(vlp16_scan(0.0, 0.0, 0.3, seed=4), 10_040_000_000)
    assert (est.roll, est.pitch) == (0.015, 0.025)  # ... and the newest sample of the stamp is the one used
    with pytest.raises(InputRejected) as info:
        corrector.update_imu(10_035_000_000, 0.0, 0.0)  # 5 ms back
    assert info.value.reason == "out_of_order"
    with pytest.raises(InputRejected) as info:
        corrector.update_imu_orientation(10_050_000_000, np.eye(3), "imu_link")  # imu_frame is base_link
    assert info.value.reason == "wrong_frame"
    corrector.update_imu(1_000_000_000, 0.03, 0.04)  # 9 s back: the bag looped
    corrector.reset(clear_imu=False)  # what the pose stage does when the scans jump back too
    _, est = corrector.process(vlp16_scan(0.0, 0.0, 0.3, seed=3), 1_000_000_000)
    assert est.reason == REASON_IMU and (est.roll, est.pitch) == (0.03, 0.04)


def test_imu_replace_makes_line_scan_height_measurable() -> None:
    corrector = PoseCorrector(replace(CONFIG_LINE, imu_mode="replace"))
    for i, (roll, pitch, z) in enumerate([(0.02, -0.03, 0.25), (-0.01, 0.04, 0.36), (0.0, 0.0, 0.30)]):
        stamp = (i + 1) * 100_000_000
        corrector.update_imu(stamp, roll, pitch)
        _, est = corrector.process(line_scan(roll, pitch, z, seed=i, noise=0.002), stamp)
        assert est.reason == REASON_IMU and est.z == pytest.approx(z, abs=0.005)


def test_bad_input_and_config_raise_typed_errors() -> None:
    corrector = PoseCorrector(CONFIG_3D)
    with pytest.raises(PointCloudFormatError):
        corrector.process(np.zeros((10, 3), dtype=np.float32), 1)
    with pytest.raises(PointCloudFormatError):
        corrector.process(np.zeros(10, dtype=[("x", "f4"), ("y", "f4")]), 1)
    with pytest.raises(StampError):
        corrector.process(vlp16_scan(0, 0, 0.3), -5)
    with pytest.raises(StampError):
        corrector.process(vlp16_scan(0, 0, 0.3), 1.5)
    with pytest.raises(ConfigError):
        GroundConfig(method="lmeds")
    with pytest.raises(ConfigError):
        GroundConfig(lidar_to_base=(0.0, 0.0, 1.0))
    with pytest.raises(ConfigError):
        GroundConfig(min_range=5.0, max_range=4.0)
    with pytest.raises(ConfigError):
        GroundConfig(smoothing=1.0)


def test_a_scan_fits_the_same_whatever_came_before():
    """Hypotheses are seeded per scan (random_state, stamp): a node that missed scans fits like the runner."""
    from weedseg_ros.core.ground import GroundConfig, PoseCorrector

    rng = np.random.default_rng(8)
    xy = rng.uniform(-3.0, 3.0, (4000, 2)) + [4.0, 0.0]
    ground = np.zeros(4000, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    ground["x"], ground["y"] = xy[:, 0], xy[:, 1]
    ground["z"] = -1.0 + 0.02 * xy[:, 0] + rng.normal(0.0, 0.01, 4000)
    # Without refinement the estimate is the best sampled hypothesis itself: it shows which samples were drawn.
    config = GroundConfig(lidar_to_base=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), nominal_height=0.0, smoothing=0.0,
                          refine=False, iterations=16)
    alone = PoseCorrector(config).process(ground, 3_000_000_000)[1]
    after_others = PoseCorrector(config)
    for stamp in (1_000_000_000, 2_000_000_000):
        after_others.process(ground, stamp)
    again = after_others.process(ground, 3_000_000_000)[1]
    assert alone.accepted and again.accepted
    assert (alone.roll, alone.pitch, alone.z) == (again.roll, again.pitch, again.z)


def _raised_bed_scan(roll: float, pitch: float, z: float, *, seed: int, bed_height: float = 0.25) -> np.ndarray:
    """A line scan whose line crosses a flat raised bed (top ``bed_height`` over the soil) for footprint y > -0.3."""
    rng = np.random.default_rng(seed)
    angle = np.linspace(-np.deg2rad(60), np.deg2rad(60), 541)
    d_lidar = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], -1)
    T = T_footprint_lidar(roll, pitch, z, LINE_MOUNT)
    origin, d = T[:3, 3], d_lidar @ T[:3, :3].T
    down = np.minimum(d[:, 2], -1e-9)
    to_bed = (bed_height - origin[2]) / down
    on_bed = origin[1] + to_bed * d[:, 1] > -0.3
    dist = np.where(on_bed, to_bed, -origin[2] / down) + rng.normal(0.0, 0.003, angle.size)
    ok = (dist > 0) & (dist < 20)
    cloud = np.zeros(int(ok.sum()), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
    cloud["x"], cloud["y"] = d_lidar[ok, 0] * dist[ok], d_lidar[ok, 1] * dist[ok]
    return cloud


def test_rejected_line_scans_do_not_pull_the_long_run_height() -> None:
    corrector = PoseCorrector(CONFIG_LINE)
    rng = np.random.default_rng(0)
    bed_reasons = set()
    for i in range(150):
        roll, pitch = rng.normal(0.0, DEG, 2)
        if i % 3 == 0:
            _, est = corrector.process(_raised_bed_scan(roll, pitch, NOMINAL_HEIGHT, seed=i), i + 1)
            bed_reasons.add(est.reason)
        else:
            corrector.process(line_scan(roll, pitch, NOMINAL_HEIGHT, seed=i), i + 1)
    assert REASON_OK not in bed_reasons  # every bed scan was rejected ...
    assert corrector.average_height == pytest.approx(NOMINAL_HEIGHT, abs=0.01)  # ... and left the height alone
    _, level = corrector.process(line_scan(0.0, 0.0, NOMINAL_HEIGHT, seed=999), 10_000)
    assert level.reason == REASON_OK and abs(level.pitch) < 0.3 * DEG


@pytest.mark.parametrize("yaw_deg, ok", [(0.0, True), (180.0, True), (75.0, True), (85.0, False), (90.0, False)])
def test_a_line_scanner_turned_sideways_is_refused_at_configuration(yaw_deg: float, ok: bool) -> None:
    yaw = math.radians(yaw_deg)
    mount = (0.4 * math.cos(yaw), 0.4 * math.sin(yaw), 0.9, 0.0, 0.6, yaw)
    if ok:
        assert abs(nominal_height_slope(extrinsic_from_xyzrpy(mount), NOMINAL_HEIGHT)) >= MIN_HEIGHT_SLOPE
        GroundConfig(sensor="linescan", lidar_to_base=mount, nominal_height=NOMINAL_HEIGHT)
    else:
        with pytest.raises(ConfigError, match="height cannot be learnt"):
            GroundConfig(sensor="linescan", lidar_to_base=mount, nominal_height=NOMINAL_HEIGHT)


def test_more_hypotheses_are_drawn_when_little_of_the_scan_is_ground():
    """15 % ground among points spread 30 cm around it: 256 hypotheses alone often miss an all-ground triplet."""

    def wrong_planes(config: GroundConfig) -> int:
        wrong = 0
        for seed in range(200):
            rng = np.random.default_rng(seed)
            n, k = 4000, 600
            ground = np.c_[rng.uniform(1, 10, k), rng.uniform(-4, 4, k), -0.3 + rng.normal(0, 0.01, k)]
            clutter = np.c_[rng.uniform(1, 10, n - k), rng.uniform(-4, 4, n - k), -0.3 + rng.uniform(-0.3, 0.3, n - k)]
            fit = fit_plane(np.vstack([ground, clutter]), config, np.random.default_rng([0, seed]))
            wrong += fit is None or abs(fit.offset - 0.3) > 0.02 or fit.inliers[:k].mean() < 0.9
        return wrong

    adaptive = GroundConfig(nominal_height=0.3, method="ransac")
    assert adaptive.iterations == 256 and adaptive.max_iterations == 2048
    fixed = GroundConfig(nominal_height=0.3, method="ransac", max_iterations=256)
    assert wrong_planes(fixed) >= 10 and wrong_planes(adaptive) <= 3
    with pytest.raises(ConfigError, match="max_iterations"):
        GroundConfig(iterations=512, max_iterations=256)


def test_pose_stage_orders_scans_and_a_malformed_scan_does_not_take_its_stamp() -> None:
    from weedseg_ros.core.stages.pose import PoseStage

    warnings: list[str] = []
    stage = PoseStage(PoseCorrector(CONFIG_3D), on_warning=lambda reason, text: warnings.append(reason))
    good = vlp16_scan(0.0, 0.0, 0.3, seed=2)
    t = 20_000_000_000
    stage.process(good, t)
    with pytest.raises(InputRejected) as info:
        stage.process(good, t)
    assert info.value.reason == "out_of_order"
    no_z = np.zeros(10, dtype=[("x", "<f4"), ("y", "<f4")])
    with pytest.raises(PointCloudFormatError):
        stage.process(no_z, t + 100_000_000)
    stage.process(good, t + 100_000_000)  # the good scan of that stamp is still taken
    with pytest.raises(MessageFormatError):
        stage.process(good[:0], 1_000_000_000)  # an empty scan after a bag loop: refused, nothing reset
    assert warnings == [] and stage.newest_scan_ns == t + 100_000_000
    stage.process(good, 1_000_000_000)
    assert warnings == ["clock_jump"] and stage.newest_scan_ns == 1_000_000_000


def test_integer_coordinates_are_levelled_as_floats_never_truncated() -> None:
    """An INT16 cloud in millimetres (coordinate_scale 0.001), or in whole metres, levels as its float twin; the
    levelled coordinates are float32, not written back into the integer fields (3.25 -> 3, -0.27 -> 0)."""
    cloud = vlp16_scan(3 * DEG, 2 * DEG, 0.33, seed=5).reshape(-1)
    cloud = cloud[np.isfinite(cloud["x"])]
    fields = [(n, "<i2" if n in "xyz" else cloud.dtype.fields[n][0]) for n in cloud.dtype.names]
    millimetres = np.empty(cloud.shape, fields)
    metres = cloud.copy()
    for name in cloud.dtype.names:
        millimetres[name] = np.rint(cloud[name] * 1000.0) if name in "xyz" else cloud[name]
        if name in "xyz":
            metres[name] = millimetres[name] / np.float32(1000.0)  # the values the integer cloud holds
    expected, expected_estimate = PoseCorrector(CONFIG_3D).process(metres, 1)
    levelled, estimate = PoseCorrector(replace(CONFIG_3D, coordinate_scale=0.001)).process(millimetres, 1)
    assert [levelled.dtype[n] for n in "xyz"] == [np.dtype(np.float32)] * 3
    assert levelled.dtype.names == cloud.dtype.names and np.array_equal(levelled["ring"], cloud["ring"])
    assert estimate.roll == pytest.approx(expected_estimate.roll, abs=1e-6)
    for name in "xyz":
        np.testing.assert_allclose(levelled[name], expected[name], atol=1e-5)
    whole = millimetres.copy()
    for name in "xyz":
        whole[name] = np.rint(millimetres[name] / 1000.0)
    levelled, _ = PoseCorrector(CONFIG_3D).process(whole, 1)
    assert np.count_nonzero(levelled["z"] != np.rint(levelled["z"])) > 0.9 * levelled.size  # not truncated
    with pytest.raises(PointCloudFormatError, match="truncate"):
        cloudlib.with_xyz(whole, np.zeros((whole.size, 3)))
