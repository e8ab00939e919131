"""Tests of weedseg_ros.core.integrator: ring buffer, decay, only-when-moved, crop, clock jumps, fields, voxel."""

from __future__ import annotations

import numpy as np
import pytest
from test_ground_scene import VELODYNE_DTYPE

from weedseg_ros.core.config import replace
from weedseg_ros.core.integrator import (
    IntegratorConfig,
    ScanIntegrator,
    resolve_point_stamps,
    voxel_representatives,
)
from weedseg_ros.core.odometry import REASON_GAP, REASON_NEWER, REASON_OLDER, PoseHistory
from weedseg_ros.core.transforms import invert_transform, make_transform, planar_transform, rotation_from_rpy
from weedseg_ros.errors import ConfigError, InputRejected, PointCloudFormatError, PoseUnavailableError, StampError

MS = 1_000_000
WIDE = IntegratorConfig(x_min=-100.0, x_max=100.0, y_min=-100.0, y_max=100.0)


def per_time_placement(local: np.ndarray, stamp: int, pose: np.ndarray, times: np.ndarray | None,
                       history: PoseHistory | None) -> np.ndarray:
    """Reference for ``ScanIntegrator._placed``: one 4x4 pose per distinct point time (``at_many``), applied
    per point (the integrator's placement before it was vectorised)."""
    if times is None or history is None:
        return local @ pose[:3, :3].T + pose[:3, 3]
    anchor = pose @ invert_transform(history.at(stamp))
    distinct, which = np.unique(times, return_inverse=True)
    poses = anchor @ history.at_many(distinct)  # (U, 4, 4) T_odom_fp at each distinct point time
    which = which.reshape(-1)
    points = np.empty_like(local)
    for axis in range(3):
        rows = poses[which, axis]  # (N, 4)
        points[:, axis] = rows[:, 0] * local[:, 0] + rows[:, 1] * local[:, 1] + rows[:, 2] * local[:, 2] + rows[:, 3]
    return points


class PerTimeIntegrator(ScanIntegrator):
    """The integrator with the per-distinct-time reference placement (tests and benchmarks/bench_integrator)."""

    _placed = staticmethod(per_time_placement)


def _scan(n: int = 50, *, seed: int = 0, scan_id: int = 0) -> np.ndarray:
    """Velodyne-layout scan (22-byte unpadded points) with traceable field values."""
    rng = np.random.default_rng(seed)
    cloud = np.zeros(n, dtype=VELODYNE_DTYPE)
    cloud["x"], cloud["y"] = rng.uniform(-1.0, 3.0, n), rng.uniform(-1.0, 1.0, n)
    cloud["z"] = rng.uniform(0.0, 0.5, n)
    cloud["intensity"] = np.arange(n) + 1000 * scan_id
    cloud["ring"] = scan_id
    cloud["time"] = np.linspace(0.0, 0.1, n)
    return cloud


def test_ring_buffer_keeps_the_newest_scans_and_reports_ages() -> None:
    integrator = ScanIntegrator(replace(WIDE, max_scans=3))
    for i in range(5):
        out = integrator.add(_scan(seed=i, scan_id=i), (i + 1) * 100 * MS, planar_transform(0.0, 0.0, 0.0))
    assert integrator.stamps == (300 * MS, 400 * MS, 500 * MS)
    assert integrator.last_report.added and integrator.last_report.evicted == 1
    assert out.size == 150 and sorted(set(out["ring"].tolist())) == [2, 3, 4]
    assert out["age"].dtype == np.float32
    for scan_id, age in ((2, 0.2), (3, 0.1), (4, 0.0)):
        np.testing.assert_allclose(out["age"][out["ring"] == scan_id], age, atol=1e-6)
    assert out["ring"][0] == 4  # newest scan first


def test_decay_time_evicts_old_scans_also_at_query_time() -> None:
    integrator = ScanIntegrator(replace(WIDE, max_scans=100, decay_time=0.25))
    for i in range(6):
        integrator.add(_scan(seed=i, scan_id=i), (i + 1) * 100 * MS, np.eye(4))
    assert integrator.stamps == (400 * MS, 500 * MS, 600 * MS)
    out = integrator.integrated(np.eye(4), 820 * MS)
    assert integrator.stamps == (600 * MS,) and set(out["ring"].tolist()) == {5}
    np.testing.assert_allclose(out["age"], 0.22, atol=1e-6)


def test_scan_is_added_only_when_moved_or_turned_enough() -> None:
    integrator = ScanIntegrator(replace(WIDE, min_move_distance=0.5, min_move_angle=0.2))
    added = []
    poses = [(0.0, 0.0), (0.2, 0.0), (0.45, 0.1), (0.55, 0.0), (0.6, 0.25), (0.65, 0.3)]
    for i, (x, yaw) in enumerate(poses):
        report = integrator.insert(_scan(seed=i), (i + 1) * 100 * MS, planar_transform(x, 0.0, yaw))
        added.append(report.added)
        assert report.reason == ("added" if report.added else "not moved")
    assert added == [True, False, False, True, True, False]
    assert integrator.stats["not moved"] == 3 and len(integrator) == 3


def test_standing_still_with_decay_keeps_the_newest_scan_in_the_output() -> None:
    """The scan the "only when moved" test compares against may decay in the same call: the new one is added."""
    integrator = ScanIntegrator(replace(WIDE, decay_time=1.0, min_move_distance=0.1, max_scans=50))
    sizes, reasons = [], []
    for k in range(25):  # 2.5 s standing still at 10 Hz
        out = integrator.add(_scan(5, seed=k, scan_id=k), (1000 + 100 * k) * MS, planar_transform(0.0, 0.0, 0.0))
        sizes.append(out.size)
        reasons.append(integrator.last_report.reason)
    assert min(sizes) == 5 and len(integrator) == 1
    assert reasons.count("added") == 3 and reasons[11] == "added" and reasons[22] == "added"  # k = 0, 11, 22


def test_an_empty_or_all_nan_scan_takes_no_buffer_slot() -> None:
    integrator = ScanIntegrator(replace(WIDE, max_scans=2))
    integrator.add(_scan(seed=0, scan_id=0), 100 * MS, np.eye(4))
    integrator.add(_scan(seed=1, scan_id=1), 200 * MS, np.eye(4))
    blinded = _scan(seed=2, scan_id=2)
    blinded["x"] = np.nan
    for k, scan in enumerate((blinded, _scan(seed=3)[:0])):
        out = integrator.add(scan, (300 + 100 * k) * MS, np.eye(4))
        assert integrator.last_report.reason == "empty" and not integrator.last_report.added
        assert sorted(set(out["ring"].tolist())) == [0, 1]  # both good scans are still there
    assert integrator.stats["empty"] == 2


def test_a_new_field_layout_restarts_the_buffer_instead_of_refusing_every_later_scan() -> None:
    integrator = ScanIntegrator(replace(WIDE, max_scans=10))
    for k in range(3):
        integrator.add(_scan(seed=k, scan_id=k), (k + 1) * 100 * MS, np.eye(4))
    wider = np.zeros(50, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("ambient", "u2")])
    wider["x"] = 1.0
    out = integrator.add(wider, 400 * MS, np.eye(4))
    report = integrator.last_report
    assert report.added and report.cleared and report.layout_changed and report.scans == 1
    assert out.size == 50 and "ambient" in out.dtype.names and integrator.stats["layout changes"] == 1
    out = integrator.add(wider, 500 * MS, np.eye(4))
    assert out.size == 100 and not integrator.last_report.layout_changed


def test_crop_window_around_the_current_pose() -> None:
    config = IntegratorConfig(x_min=-0.5, x_max=1.0, y_min=-0.25, y_max=0.5, crop_z=True, z_min=0.1, z_max=0.4)
    integrator = ScanIntegrator(config)
    rng = np.random.default_rng(4)
    clouds, poses = [], []
    for i in range(4):
        cloud = _scan(400, seed=i, scan_id=i)
        pose = planar_transform(0.3 * i, 0.1 * i, 0.2 * i)
        clouds.append(cloud)
        poses.append(pose)
        integrator.insert(cloud, (i + 1) * 100 * MS, pose)
    now = planar_transform(0.5, 0.2, 0.4 + rng.uniform(0, 0.1))
    out = integrator.integrated(now, 500 * MS)
    expected = []
    for cloud, pose in zip(clouds, poses):  # independent check: odom points seen from the query pose
        local = np.stack([cloud[n] for n in "xyz"], 1).astype(np.float64)
        odom = local @ pose[:3, :3].T + pose[:3, 3]
        query = (odom - now[:3, 3]) @ now[:3, :3]
        inside = ((query[:, 0] >= -0.5) & (query[:, 0] <= 1.0) & (query[:, 1] >= -0.25) & (query[:, 1] <= 0.5)
                  & (query[:, 2] >= 0.1) & (query[:, 2] <= 0.4))
        expected.extend(zip(cloud["ring"][inside].tolist(), cloud["intensity"][inside].tolist()))
        mine = out[out["ring"] == cloud["ring"][0]]
        np.testing.assert_allclose(np.sort(mine["x"]), np.sort(odom[inside, 0]).astype(np.float32), atol=1e-5)
    assert sorted(zip(out["ring"].tolist(), out["intensity"].tolist())) == sorted(expected)
    assert 0 < out.size < 1600


def test_scans_outside_the_window_are_skipped() -> None:
    integrator = ScanIntegrator(IntegratorConfig(x_min=-1.0, x_max=4.0, y_min=-1.0, y_max=1.0))
    integrator.insert(_scan(seed=1, scan_id=1), 100 * MS, planar_transform(0.0, 0.0, 0.0))
    integrator.insert(_scan(seed=2, scan_id=2), 200 * MS, planar_transform(50.0, 0.0, 0.0))
    out = integrator.integrated(planar_transform(50.0, 0.0, 0.0), 200 * MS)
    assert set(out["ring"].tolist()) == {2} and out.size == 50


def test_backward_clock_jump_clears_and_duplicate_stamp_raises() -> None:
    integrator = ScanIntegrator(WIDE)
    for i in range(3):
        integrator.insert(_scan(seed=i), (i + 5) * 100 * MS, np.eye(4))
    with pytest.raises(StampError):
        integrator.insert(_scan(), 700 * MS, np.eye(4))
    report = integrator.insert(_scan(seed=9, scan_id=9), 100 * MS, np.eye(4))
    assert report.cleared and report.added and len(integrator) == 1 and integrator.stats["cleared"] == 1
    assert set(integrator.integrated(np.eye(4), 100 * MS)["ring"].tolist()) == {9}


def test_every_field_is_preserved_nan_dropped_and_organized_input_flattened() -> None:
    cloud = _scan(60, scan_id=7).reshape(6, 10)
    cloud["x"][2, 3] = np.nan
    cloud["z"][4, 0] = np.inf
    integrator = ScanIntegrator(WIDE)
    pose = planar_transform(2.0, -1.0, np.pi / 2)
    out = integrator.add(cloud, 10 * MS, pose)
    assert out.dtype.names == ("x", "y", "z", "intensity", "ring", "time", "age", "point_id")
    assert [out.dtype[n] for n in ("intensity", "ring", "time")] == [np.float32, np.uint16, np.float32]
    flat = cloud.reshape(-1)
    finite = np.isfinite(flat["x"]) & np.isfinite(flat["z"])
    assert out.size == 58
    np.testing.assert_array_equal(out["intensity"], flat["intensity"][finite])
    np.testing.assert_array_equal(out["time"], flat["time"][finite])
    assert np.all(out["ring"] == 7)
    np.testing.assert_allclose(out["x"], 2.0 - flat["y"][finite], atol=1e-5)
    np.testing.assert_allclose(out["y"], -1.0 + flat["x"][finite], atol=1e-5)
    np.testing.assert_allclose(out["z"], flat["z"][finite], atol=1e-6)
    other = np.zeros(5, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
    assert integrator.insert(other, 20 * MS, pose).layout_changed  # see the layout test below


def test_voxel_downsampling_keeps_the_newest_real_point_per_voxel() -> None:
    integrator = ScanIntegrator(replace(WIDE, voxel_size=0.25))
    for i in range(3):
        integrator.insert(_scan(300, seed=i, scan_id=i), (i + 1) * 100 * MS, np.eye(4))
    out = integrator.integrated(np.eye(4), 300 * MS)
    full = ScanIntegrator(WIDE)
    for i in range(3):
        full.insert(_scan(300, seed=i, scan_id=i), (i + 1) * 100 * MS, np.eye(4))
    everything = full.integrated(np.eye(4), 300 * MS)
    cells = np.floor(np.stack([everything[n] for n in "xyz"], 1) / 0.25).astype(np.int64)
    unique_cells, cell_of_point = np.unique(cells, axis=0, return_inverse=True)
    cell_of_point = cell_of_point.reshape(-1)
    assert out.size == unique_cells.shape[0] < everything.size
    newest = np.full(unique_cells.shape[0], -1)
    np.maximum.at(newest, cell_of_point, everything["ring"].astype(int))  # ring = scan id
    out_cells = np.floor(np.stack([out[n] for n in "xyz"], 1) / 0.25).astype(np.int64)
    out_index = np.array([np.flatnonzero((unique_cells == c).all(1))[0] for c in out_cells])
    assert np.unique(out_index).size == out.size  # one point per voxel
    np.testing.assert_array_equal(out["ring"], newest[out_index])  # ... from the newest scan in it
    # a real measurement: its (intensity, ring) pair exists in the input, nothing averaged
    assert set(zip(out["intensity"].tolist(), out["ring"].tolist())) <= set(
        zip(everything["intensity"].tolist(), everything["ring"].tolist()))


def test_voxel_representatives_first_occurrence_and_limits() -> None:
    points = np.array([[0.1, 0.1, 0.1], [0.2, 0.05, 0.3], [1.1, 0.0, 0.0], [-0.1, 0.0, 0.0], [1.2, 0.1, 0.1]])
    np.testing.assert_array_equal(voxel_representatives(points, 0.5), [0, 2, 3])
    with pytest.raises(ConfigError):
        voxel_representatives(points, 0.0)
    with pytest.raises(PointCloudFormatError):
        voxel_representatives(np.array([[1e7, 0.0, 0.0]]), 0.01)


def test_per_point_times_with_history_remove_the_motion_during_a_sweep() -> None:
    """A wall at odom x = 5 scanned while driving at 2 m/s: per-point poses put every point on the wall."""
    speed, sweep = 2.0, 0.1
    history = PoseHistory(10_000 * MS)
    for k in range(0, 31):
        history.add(k * 10 * MS, planar_transform(speed * k * 0.01, 0.0, 0.0))
    stamp = 100 * MS
    n = 200
    cloud = np.zeros(n, dtype=VELODYNE_DTYPE)
    cloud["time"] = np.linspace(0.0, sweep, n)
    times, _ = resolve_point_stamps(cloud, stamp, 10 ** 9)
    robot_x = speed * times * 1e-9
    cloud["x"] = 5.0 - robot_x  # wall seen from the robot's pose at each point's own time
    cloud["y"] = np.linspace(-1, 1, n)
    T_scan = history.at(stamp)
    corrected = ScanIntegrator(WIDE).add(cloud, stamp, T_scan, point_times=times, history=history)
    np.testing.assert_allclose(corrected["x"], 5.0, atol=1e-5)
    np.testing.assert_allclose(corrected["age"], -(times - stamp) * 1e-9, atol=1e-6)
    smeared = ScanIntegrator(WIDE).add(cloud, stamp, T_scan, point_times=times)
    assert np.ptp(smeared["x"]) == pytest.approx(speed * sweep, rel=1e-3)
    late = times + 200 * MS  # beyond the odometry: the error propagates, nothing is added
    integrator = ScanIntegrator(WIDE)
    with pytest.raises(PoseUnavailableError):
        integrator.insert(cloud, stamp, T_scan, point_times=late, history=history)
    assert len(integrator) == 0
    with pytest.raises(StampError):
        integrator.insert(cloud, stamp, T_scan, point_times=times[:10], history=history)


def _odometry(kind: str, seed: int, *, n: int = 16, step_ms: int = 20, first_ms: int = 0, **kwargs) -> PoseHistory:
    """Samples every ``step_ms`` from ``first_ms``: 'wild' 6-DoF (independent random rotations, turns up to 180 degrees
    between samples), 'smooth' 6-DoF (a random walk in roll, pitch and yaw) or 'planar' (x, y, yaw; turning
    both ways)."""
    rng = np.random.default_rng(seed)
    history = PoseHistory(10_000 * MS, **kwargs)
    rpy = rng.uniform(-np.pi, np.pi, 3)
    xyz = rng.uniform(-50.0, 50.0, 3)
    for k in range(n):
        if kind == "wild":
            rpy = rng.uniform(-np.pi, np.pi, 3)
            xyz = rng.uniform(-50.0, 50.0, 3)
        else:
            rpy = rpy + (rng.normal(0.0, 0.05, 3) if kind == "smooth" else (0.0, 0.0, rng.uniform(-0.05, 0.05)))
            xyz = xyz + rng.normal(0.0, 0.05, 3)
        if kind == "planar":
            rpy[:2] = xyz[2] = 0.0
        history.add((first_ms + k * step_ms) * MS, make_transform(rotation_from_rpy(*rpy), xyz))
    return history


def _timed_scan(n: int, stamp: int, times: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A scan (points up to 30 m) and its per-point stamps over [stamp, stamp + 100 ms]: 'distinct' (every
    point its own time, shuffled as in a column-major organized cloud), 'firings' (16 points per time) or
    'samples' (many points exactly at odometry sample stamps, the bracket boundaries)."""
    rng = np.random.default_rng(seed)
    cloud = _scan(n, seed=seed)
    cloud["x"], cloud["y"] = rng.uniform(-30.0, 30.0, n), rng.uniform(-30.0, 30.0, n)
    offsets = {"distinct": rng.permutation(np.linspace(0, 100 * MS, n).astype(np.int64)),
               "firings": np.repeat(np.arange(0, n, 16) * (100 * MS // n), 16)[:n],
               "samples": rng.choice(np.arange(0, 101, 20) * MS, n)}[times]
    return cloud, stamp + offsets


def _placements(cloud: np.ndarray, stamp: int, times: np.ndarray, history: PoseHistory) -> tuple[np.ndarray, ...]:
    local = np.stack([cloud[n] for n in "xyz"], 1).astype(np.float64)
    pose = planar_transform(3.0, -2.0, 0.7)  # anchor: the scan's pose differs from the history's
    return (ScanIntegrator._placed(local, stamp, pose, times, history),
            per_time_placement(local, stamp, pose, times, history))


@pytest.mark.parametrize("kind", ["wild", "smooth", "planar"])
@pytest.mark.parametrize("times", ["distinct", "firings", "samples"])
def test_vectorised_per_point_poses_equal_the_per_time_reference(kind: str, times: str) -> None:
    history = _odometry(kind, seed=len(kind) + len(times))
    stamp = 100 * MS
    cloud, stamps = _timed_scan(10_000, stamp, times, seed=len(times))  # several blocks, the last one partial
    vectorised, reference = _placements(cloud, stamp, stamps, history)
    assert np.abs(vectorised - reference).max() <= 1e-9
    at_stamp = _placements(cloud, stamp, np.full_like(stamps, stamp), history)[1]
    assert np.ptp(np.linalg.norm(reference - at_stamp, axis=1)) > 0.1  # the points really move with their times
    outs = [integrator.add(cloud, stamp, planar_transform(3.0, -2.0, 0.7), point_times=stamps, history=history)
            for integrator in (ScanIntegrator(WIDE), PerTimeIntegrator(WIDE))]
    for name in "xyz":
        np.testing.assert_allclose(outs[0][name], outs[1][name], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(outs[0]["intensity"], outs[1]["intensity"])


@pytest.mark.parametrize("kind", ["wild", "planar"])
def test_per_point_poses_extrapolated_and_from_a_single_sample_equal_the_reference(kind: str) -> None:
    history = _odometry(kind, seed=3, n=8, max_extrapolation_ns=40 * MS)  # samples 0..140 ms
    cloud, stamps = _timed_scan(3000, 60 * MS, "distinct", seed=5)  # up to 20 ms beyond the newest sample
    vectorised, reference = _placements(cloud, 60 * MS, stamps, history)
    assert np.abs(vectorised - reference).max() <= 1e-9
    single = PoseHistory(10_000 * MS)
    single.add(60 * MS, history.at(40 * MS))
    vectorised, reference = _placements(cloud, 60 * MS, np.full_like(stamps, 60 * MS), single)
    assert np.abs(vectorised - reference).max() <= 1e-9
    with pytest.raises(PoseUnavailableError) as err:
        _placements(cloud, 60 * MS, stamps, single)
    assert err.value.reason == REASON_NEWER


@pytest.mark.parametrize("late_ms, early_ms, reason", [(10, 0, REASON_NEWER), (0, 10, REASON_OLDER),
                                                       (10, 10, REASON_OLDER), (0, 0, REASON_GAP)])
def test_per_point_poses_fail_with_the_reference_reason_and_add_nothing(late_ms, early_ms, reason) -> None:
    history = _odometry("smooth", seed=1, n=10, first_ms=60, max_gap_ns=30 * MS)  # samples 60..240 ms
    if reason == REASON_GAP:
        gapped = PoseHistory(10_000 * MS, max_gap_ns=30 * MS)
        for stamp in history.stamps:
            if not 120 * MS < stamp < 180 * MS:  # a 60 ms hole inside the scan
                gapped.add(int(stamp), history.at(int(stamp)))
        history = gapped
    cloud, stamps = _timed_scan(2000, 100 * MS, "distinct", seed=2)
    if late_ms:
        stamps[5] = (240 + late_ms) * MS
    if early_ms:
        stamps[7] = (60 - early_ms) * MS
    errors = []
    for integrator in (ScanIntegrator(WIDE), PerTimeIntegrator(WIDE)):
        with pytest.raises(PoseUnavailableError) as err:
            integrator.insert(cloud, 100 * MS, history.at(100 * MS), point_times=stamps, history=history)
        errors.append(err.value)
        assert len(integrator) == 0
    assert errors[0].reason == errors[1].reason == reason
    assert errors[0].retry_later == errors[1].retry_later == (reason == REASON_NEWER)


def test_named_point_time_fields_are_read_as_set_and_refused_when_impossible() -> None:
    cloud = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("t", "u4"), ("timestamp", "f8")])
    cloud["t"] = [0, 1000, 2_000_000]
    cloud["timestamp"] = [1.5, 1.25, 2.0]
    times, how = resolve_point_stamps(cloud, 10 ** 9, 10 ** 9, field="t", unit="ns")
    np.testing.assert_array_equal(times, [10 ** 9, 10 ** 9 + 1000, 1_002_000_000])
    assert (how.field, how.unit, how.relative) == ("t", "ns", True)
    times, _ = resolve_point_stamps(cloud, 1_400_000_000, 10 ** 9, field="timestamp", relative=False)
    np.testing.assert_array_equal(times, [1_500_000_000, 1_250_000_000, 2_000_000_000])
    with pytest.raises(InputRejected) as err:  # the same absolute seconds taken as relative: 2 s after the stamp
        resolve_point_stamps(cloud, 1_400_000_000, 10 ** 9, field="timestamp")
    assert err.value.reason == "point_time_units" and "'timestamp'" in str(err.value)
    with pytest.raises(PointCloudFormatError):  # a named field the cloud lacks: refused, never placed unmoved
        resolve_point_stamps(cloud, 0, 10 ** 9, field="time")
    with pytest.raises(ConfigError):
        resolve_point_stamps(cloud, 0, 10 ** 9, field="t", unit="ms")


S0 = 1_700_000_000 * 10 ** 9 + 123_456_789  # a header stamp of a real clock (ns since the epoch)
SPAN = 10 ** 9


def _driver_clouds(offsets_s: np.ndarray, stamp_ns: int) -> dict[str, np.ndarray]:
    """One sweep in the time field of each supported driver (the layouts' types), from per-point offsets [s]."""
    xyz = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    clouds = {
        "velodyne": np.zeros(offsets_s.size, xyz + [("ring", "<u2"), ("time", "<f4")]),
        "ouster": np.zeros(offsets_s.size, xyz + [("t", "<u4")]),
        "nebula": np.zeros(offsets_s.size, xyz + [("time_stamp", "<u4")]),
        "livox": np.zeros(offsets_s.size, xyz + [("timestamp", "<f8")]),
        "hesai": np.zeros(offsets_s.size, xyz + [("ring", "<u2"), ("timestamp", "<f8")]),
    }
    offsets_ns = np.rint(offsets_s * 1e9)
    clouds["velodyne"]["time"] = offsets_s
    clouds["ouster"]["t"] = offsets_ns
    clouds["nebula"]["time_stamp"] = offsets_ns
    clouds["livox"]["timestamp"] = stamp_ns + offsets_ns  # livox_ros_driver2: absolute ns
    clouds["hesai"]["timestamp"] = (stamp_ns + offsets_ns) / 1e9  # Hesai ROS 2.0: absolute s
    return clouds


@pytest.mark.parametrize("stamp_ns", [S0, 50 * MS])  # a real clock, and a simulation clock just after 0
def test_auto_reads_every_supported_drivers_time_field_to_the_same_stamps(stamp_ns: int) -> None:
    offsets = np.linspace(0.0, 0.0999, 7)
    expected = stamp_ns + np.rint(offsets * 1e9).astype(np.int64)
    readings = {}
    for driver, cloud in _driver_clouds(offsets, stamp_ns).items():
        times, how = resolve_point_stamps(cloud, stamp_ns, SPAN)
        # float32 seconds carry ~4 ns at 0.1 s; float64 absolute ns ~256 ns, absolute s ~240 ns at 1.7e9 s
        np.testing.assert_allclose(times, expected, rtol=0, atol=300, err_msg=driver)
        readings[driver] = (how.field, how.unit, how.relative)
    assert readings == {"velodyne": ("time", "s", True), "ouster": ("t", "ns", True),
                        "nebula": ("time_stamp", "ns", True), "livox": ("timestamp", "ns", False),
                        "hesai": ("timestamp", "s", False)}


def test_auto_without_a_known_field_gives_none_and_impossible_times_a_reason_of_their_own() -> None:
    bare = np.zeros(4, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4")])
    assert resolve_point_stamps(bare, S0, SPAN) == (None, None)
    clouds = _driver_clouds(np.linspace(0.0, 0.1, 5), S0)
    wrong = {
        "velodyne": ("time", clouds["velodyne"]["time"] * 1000.0),  # milliseconds: 100 "s" into the sweep
        "ouster": ("t", clouds["ouster"]["t"].astype(np.float64) * 20),  # 2 s "sweep"
        "livox": ("timestamp", clouds["livox"]["timestamp"] - 3600e9),  # a clock an hour off the header
        "hesai": ("timestamp", clouds["hesai"]["timestamp"] * 1e3),  # milliseconds since the epoch
    }
    for driver, (field, values) in wrong.items():
        cloud = clouds[driver]
        cloud[field] = values
        with pytest.raises(InputRejected) as err:
            resolve_point_stamps(cloud, S0, SPAN)
        assert err.value.reason == "point_time_units", driver
    nan = clouds["nebula"].astype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("time_stamp", "f4")])
    nan["time_stamp"][2] = np.nan
    with pytest.raises(InputRejected) as err:
        resolve_point_stamps(nan, S0, SPAN)
    assert err.value.reason == "point_time_invalid"


def test_empty_buffer_and_bad_input() -> None:
    integrator = ScanIntegrator(WIDE)
    empty = integrator.integrated(np.eye(4), 5)
    assert empty.size == 0 and empty.dtype.names == ("x", "y", "z", "age", "point_id")
    with pytest.raises(PointCloudFormatError):
        integrator.insert(np.zeros((4, 3)), 1, np.eye(4))
    for odd in ([("x", "f4", (2,)), ("y", "f4"), ("z", "f4")], [("x", "f4"), ("y", "f4"), ("z", "S4")]):
        with pytest.raises(PointCloudFormatError, match="one int or float per point"):
            integrator.insert(np.zeros(4, dtype=odd), 1, np.eye(4))
    with pytest.raises(StampError):
        integrator.insert(_scan(), -3, np.eye(4))
    with pytest.raises(ConfigError):
        IntegratorConfig(x_min=2.0, x_max=1.0)
    with pytest.raises(ConfigError):
        IntegratorConfig(max_scans=0)


def test_crop_is_exact_for_a_tilted_query_pose() -> None:
    from weedseg_ros.core.transforms import make_transform, rotation_from_rpy

    config = IntegratorConfig(x_min=-0.5, x_max=1.0, y_min=-0.5, y_max=0.5)
    integrator = ScanIntegrator(config)
    cloud = _scan(2000, seed=3)
    rng = np.random.default_rng(5)
    # Beyond the level window's x-y extent but high up: a pitched window reaches them.
    cloud["x"], cloud["z"] = rng.uniform(1.5, 3.0, cloud.size), rng.uniform(1.5, 4.0, cloud.size)
    integrator.insert(cloud, 100 * MS, np.eye(4))
    now = make_transform(rotation_from_rpy(0.0, 0.5, 0.0), (0.0, 0.0, 0.0))
    out = integrator.integrated(now, 100 * MS)
    local = np.stack([cloud[n] for n in "xyz"], 1).astype(np.float64) @ now[:3, :3]
    inside = (local[:, 0] >= -0.5) & (local[:, 0] <= 1.0) & (local[:, 1] >= -0.5) & (local[:, 1] <= 0.5)
    assert out.size == int(inside.sum()) > 0
    np.testing.assert_array_equal(np.sort(out["intensity"]), np.sort(cloud["intensity"][inside]))


def test_point_ids_are_given_once_and_travel_with_their_points() -> None:
    """Each added point gets the next id; a point keeps its id in every integrated cloud it is in, and ids
    keep counting over a cleared buffer (a layout change) so they never repeat while points live."""
    integrator = ScanIntegrator(WIDE)
    first = integrator.add(_scan(5), 10 * MS, np.eye(4))
    assert first["point_id"].dtype == np.uint32
    assert sorted(first["point_id"]) == [0, 1, 2, 3, 4]
    second = integrator.add(_scan(5, seed=1), 20 * MS, planar_transform(0.1, 0.0, 0.0))
    newest, older = second[:5], second[5:]
    assert sorted(newest["point_id"]) == [5, 6, 7, 8, 9]
    for pid in first["point_id"]:  # the same point: the same id, the same position
        row_first = first[first["point_id"] == pid]
        row_now = older[older["point_id"] == pid]
        assert row_now.size == 1 and row_now["x"][0] == row_first["x"][0]
    integrator.clear()
    third = integrator.add(_scan(3), 30 * MS, np.eye(4))
    assert sorted(third["point_id"]) == [10, 11, 12]


def test_point_ids_wrap_at_32_bits() -> None:
    integrator = ScanIntegrator(WIDE)
    integrator._next_id = (1 << 32) - 2
    out = integrator.add(_scan(4), 10 * MS, np.eye(4))
    assert sorted(out["point_id"].tolist()) == [0, 1, (1 << 32) - 2, (1 << 32) - 1]


def test_integer_coordinates_come_out_as_float_odom_coordinates() -> None:
    cloud = np.zeros(3, dtype=[("x", "<i2"), ("y", "<i2"), ("z", "<i2"), ("ring", "<u2")])
    cloud["x"], cloud["ring"] = [1, 2, 3], [4, 5, 6]
    out = ScanIntegrator(WIDE).add(cloud, 10 * MS, planar_transform(0.25, -0.5, 0.0))
    assert out.dtype["x"] == np.float32 and out.dtype["ring"] == np.uint16
    np.testing.assert_allclose(np.sort(out["x"]), [1.25, 2.25, 3.25])
    np.testing.assert_allclose(out["y"], -0.5)
