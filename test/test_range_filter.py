"""Tests of weedseg_ros.core.range_filter: range smoothing along scan lines, edges kept, every layout."""

from __future__ import annotations

import numpy as np
import numpy.lib.recfunctions  # noqa: F401  (drop_fields)
import pytest

from weedseg_ros.core.ground import GroundConfig, PoseCorrector
from weedseg_ros.core.range_filter import scan_lines, smooth_ranges
from weedseg_ros.core.stages.pose import PoseStage
from weedseg_ros.errors import ConfigError

DTYPE = np.dtype([("x", np.float32), ("y", np.float32), ("z", np.float32), ("intensity", np.float32),
                  ("ring", np.uint16), ("time", np.float32)])
ELEVATIONS = np.radians(np.linspace(-15.0, 15.0, 16))
HEIGHT = 1.2  # lidar over a level floor


def _beams(firings: int) -> np.ndarray:
    """(firings, 16, 3) unit beam directions of a VLP-16-like sweep, columns in ring order."""
    azimuth = np.radians(np.arange(firings) * 360.0 / firings)
    ce, se = np.cos(ELEVATIONS), np.sin(ELEVATIONS)
    return np.stack([ce[None] * np.cos(azimuth)[:, None], ce[None] * np.sin(azimuth)[:, None],
                     np.broadcast_to(se, (firings, 16))], axis=-1)


def _floor_ranges(directions: np.ndarray) -> np.ndarray:
    """True ranges to the floor z = -HEIGHT (beams pointing up: a ceiling at 4 m)."""
    down = directions[..., 2] < -1e-6
    return np.where(down, HEIGHT / np.maximum(-directions[..., 2], 1e-6), 4.0 / np.maximum(directions[..., 2], 1e-6))


def _cloud(directions: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    cloud = np.zeros(ranges.shape, DTYPE)
    points = directions * ranges[..., None]
    cloud["x"], cloud["y"], cloud["z"] = points[..., 0], points[..., 1], points[..., 2]
    cloud["intensity"] = np.arange(cloud.size, dtype=np.float32).reshape(cloud.shape) % 97
    cloud["ring"] = np.broadcast_to(np.arange(16, dtype=np.uint16), ranges.shape) if ranges.ndim == 2 else 0
    cloud["time"] = np.arange(cloud.size, dtype=np.float32).reshape(cloud.shape) * 1e-6
    return cloud


def _range(cloud: np.ndarray) -> np.ndarray:
    return np.sqrt(cloud["x"].astype(np.float64) ** 2 + cloud["y"] ** 2 + cloud["z"] ** 2)


def _noisy_sweep(noise: float = 0.025, firings: int = 1800, seed: int = 0):
    directions = _beams(firings)
    truth = _floor_ranges(directions)
    ranges = truth + np.random.default_rng(seed).normal(0.0, noise, truth.shape)
    return directions, truth, _cloud(directions, ranges)


def test_noise_on_a_surface_is_reduced_along_the_beams():
    directions, truth, cloud = _noisy_sweep()
    smoothed, layout = smooth_ranges(cloud, 4, 0.06)
    assert layout == "organized"
    before = np.sqrt(np.mean((_range(cloud) - truth) ** 2))
    after = np.sqrt(np.mean((_range(smoothed) - truth) ** 2))
    assert before == pytest.approx(0.025, rel=0.05)
    assert after < before / 2.2  # 9 samples: about a third, less what the tolerance leaves out
    # Each point moved along its own beam only; every other field is the input's.
    moved = np.stack([smoothed[n] for n in "xyz"], axis=-1).astype(np.float64)
    unit = moved / np.linalg.norm(moved, axis=-1, keepdims=True)
    assert np.allclose(np.cross(unit, directions), 0.0, atol=1e-6)
    for name in ("intensity", "ring", "time"):
        np.testing.assert_array_equal(smoothed[name], cloud[name])
    assert smoothed.shape == cloud.shape and smoothed.dtype == cloud.dtype


def _scan_line(truth: np.ndarray, noise: float, seed: int = 1) -> np.ndarray:
    """A flat line scan (beams in the x-y plane) with the given true ranges."""
    angles = np.linspace(-1.0, 1.0, truth.size)
    directions = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=-1)
    ranges = truth + np.random.default_rng(seed).normal(0.0, noise, truth.shape)
    return _cloud(directions, ranges)


def test_range_steps_are_not_blurred():
    # A plant front 40 cm before the soil: a plain moving mean would pull the points by the edge 10-20 cm.
    truth = np.where(np.arange(400) % 100 < 50, 3.0, 2.6)
    cloud = _scan_line(truth, noise=0.01)
    smoothed, layout = smooth_ranges(cloud, 4, 0.06, line_scan=True)
    assert layout == "line"
    assert np.max(np.abs(_range(smoothed) - truth)) < 0.04
    assert np.sqrt(np.mean((_range(smoothed) - truth) ** 2)) < 0.006


def test_a_narrow_object_keeps_its_own_range():
    truth = np.full(200, 3.0)
    truth[100:102] = 2.7  # a stem two beams wide, among the soil behind it
    cloud = _scan_line(truth, noise=0.005)
    smoothed, _ = smooth_ranges(cloud, 4, 0.06, line_scan=True)
    assert np.all(np.abs(_range(smoothed)[100:102] - 2.7) < 0.015)
    assert np.all(np.abs(_range(smoothed)[95:100] - 3.0) < 0.015)


def test_no_returns_neither_move_nor_pull():
    # Real ranges of 3 cm, within the 4 cm tolerance of a "no return" at 0 m: were it averaged in, its
    # neighbours would move by a third of a centimetre.
    truth = np.full(60, 0.03)
    cloud = _scan_line(truth, noise=0.0)
    cloud["x"][10], cloud["y"][10], cloud["z"][10] = np.nan, np.nan, np.nan
    cloud["x"][20], cloud["y"][20], cloud["z"][20] = 0.0, 0.0, 0.0  # "no return" as some drivers mark it
    cloud["x"][30] = np.inf
    smoothed, _ = smooth_ranges(cloud, 4, 0.04, line_scan=True)
    assert np.isnan(smoothed["x"][10]) and smoothed["x"][20] == 0.0 and smoothed["x"][30] == np.inf
    good = np.isfinite(_range(cloud)) & (_range(cloud) > 0)
    np.testing.assert_allclose(_range(smoothed)[good], 0.03, rtol=1e-6)


def test_a_range_field_moves_with_the_point_and_integers_are_rounded():
    truth = np.full(50, 3.0)
    cloud = _scan_line(truth, noise=0.02, seed=8)
    with_range = np.zeros(cloud.shape, cloud.dtype.descr + [("range", np.uint32)])
    for name in cloud.dtype.names:
        with_range[name] = cloud[name]
    with_range["range"] = np.rint(_range(cloud) * 1000.0)  # mm, as Ouster's driver gives it
    smoothed, _ = smooth_ranges(with_range, 4, 0.06, line_scan=True)
    assert np.abs(smoothed["range"].astype(np.float64) - 1000.0 * _range(smoothed)).max() <= 1.0
    assert np.abs(smoothed["range"].astype(np.float64) - 1000.0 * _range(cloud)).max() > 10.0
    # Integer coordinates (mm) with nothing to smooth stay exactly where they were.
    millimetres = np.zeros(200, [("x", np.int32), ("y", np.int32), ("z", np.int32)])
    millimetres["x"] = np.arange(200) * 7 - 700
    millimetres["y"], millimetres["z"] = 3000, -1200
    same, _ = smooth_ranges(millimetres, 4, 0.04, line_scan=True)
    np.testing.assert_array_equal(same, millimetres)


def test_layouts_give_the_same_scan_lines():
    _, _, organized = _noisy_sweep(firings=720, seed=3)
    reference, _ = smooth_ranges(organized, 3, 0.06)
    # The same sweep stored rings x firings (Ouster-like rows), and without a ring field.
    transposed, layout = smooth_ranges(np.ascontiguousarray(organized.T), 3, 0.06)
    assert layout == "organized"
    np.testing.assert_array_equal(transposed.T, reference)
    no_ring = np.lib.recfunctions.drop_fields(organized, "ring", usemask=False)
    without, _ = smooth_ranges(no_ring, 3, 0.06)  # the longer axis is the scan line
    for name in "xyz":
        np.testing.assert_array_equal(without[name], reference[name])
    # Flat, shuffled, as a driver that drops "no return" points may hand it over: rings ordered by azimuth.
    # Its lines start at -180 deg, the organized ones at 0 deg: the points by either seam differ.
    order = np.random.default_rng(4).permutation(organized.size)
    flat, layout = smooth_ranges(organized.reshape(-1)[order], 3, 0.06)
    assert layout == "rings"
    firing = np.repeat(np.arange(720), 16)[order]
    away = (np.abs(firing - 360) > 4) & (firing > 3) & (firing < 716)
    np.testing.assert_allclose(flat["z"][away], reference.reshape(-1)[order]["z"][away], atol=1e-6)
    assert not np.allclose(flat["z"], organized.reshape(-1)[order]["z"])


def test_flat_rings_are_laid_out_one_after_the_other():
    _, _, organized = _noisy_sweep(firings=90, seed=5)
    flat = organized.reshape(-1)
    flat = flat[~((flat["ring"] == 3) & (np.arange(flat.size) % 3 == 0))]  # ring 3 lost a third of its points
    for cloud in (flat, flat[None, :]):  # a height-1 PointCloud2 is flat
        lines, layout = scan_lines(cloud, separation=2)
        assert layout == "rings" and lines.shape == (1, flat.size + 15 * 2)
        row = lines[0]
        assert np.count_nonzero(row == -1) == 30 and np.all(np.sort(row[row >= 0]) == np.arange(flat.size))
        runs = np.split(row, np.flatnonzero(row == -1))
        runs = [run[run >= 0] for run in runs if np.any(run >= 0)]
        assert [len(run) for run in runs] == [90] * 3 + [60] + [90] * 12
        for ring, run in enumerate(runs):  # one ring per run, by increasing azimuth
            assert np.all(flat["ring"][run] == ring)
            assert np.all(np.diff(np.arctan2(flat["y"][run], flat["x"][run])) > 0)
    # More distinct 'ring' values than a lidar has lasers: not laser numbers.
    odd = flat.copy()
    odd["ring"] = np.arange(odd.size) % 5000
    assert scan_lines(odd) == (None, "unordered")


def test_organized_scan_lines_follow_the_ring_field():
    _, _, organized = _noisy_sweep(firings=12, seed=9)  # 12 firings x 16 rings: lines along the shorter axis
    index = np.arange(organized.size).reshape(organized.shape)
    odd = organized.copy()
    odd[5, 7] = np.zeros((), odd.dtype)  # one record zeroed whole by a filter (ring 0 among ring 7)
    for cloud in (organized, odd):
        lines, layout = scan_lines(cloud)
        assert layout == "organized"
        np.testing.assert_array_equal(lines, index.T)
        lines, _ = scan_lines(np.ascontiguousarray(cloud.T))  # rings x columns: lines are the rows
        np.testing.assert_array_equal(lines, index.reshape(cloud.T.shape))
    square = np.lib.recfunctions.drop_fields(organized[:12, :12], "ring", usemask=False)
    assert scan_lines(square) == (None, "unordered")  # no ring, no longer axis: cannot tell


def test_unordered_and_off_leave_the_cloud_as_it_is():
    _, _, organized = _noisy_sweep(firings=90)
    no_ring = np.lib.recfunctions.drop_fields(organized, "ring", usemask=False).reshape(-1)
    same, layout = smooth_ranges(no_ring, 4, 0.06)
    assert same is no_ring and layout == "unordered"
    same, layout = smooth_ranges(organized, 0, 0.06)
    assert same is organized and layout == "off"
    for window, tolerance in ((-1, 0.06), (True, 0.06), (2.0, 0.06), (4, -0.1), (4, float("nan"))):
        with pytest.raises(ConfigError):
            smooth_ranges(organized, window, tolerance)


def test_pose_corrector_levels_the_smoothed_ranges():
    _, _, cloud = _noisy_sweep(noise=0.02, seed=6)
    mount = (0.0, 0.0, HEIGHT, 0.0, 0.0, 0.0)
    heights = {}
    for window in (0, 4):
        corrector = PoseCorrector(GroundConfig(lidar_to_base=mount, range_smoothing_window=window))
        levelled, estimate = corrector.process(cloud, 1)
        assert estimate.accepted
        floor = levelled[levelled["z"] < 0.5]
        heights[window] = float(np.std(floor["z"]))
    assert heights[4] < heights[0] / 2
    assert corrector.last_range_layout == "organized"


def test_pose_stage_reports_an_unordered_scan():
    _, _, cloud = _noisy_sweep(firings=900)
    no_ring = np.lib.recfunctions.drop_fields(cloud, "ring", usemask=False).reshape(1, -1)  # height 1
    warnings = []
    stage = PoseStage(PoseCorrector(GroundConfig(lidar_to_base=(0.0, 0.0, HEIGHT, 0.0, 0.0, 0.0),
                                                 range_smoothing_window=4)),
                      on_warning=lambda reason, text: warnings.append(reason))
    levelled, _ = stage.process(no_ring, 1)
    assert warnings == ["range_smoothing_skipped"] and levelled.size == np.count_nonzero(np.isfinite(no_ring["x"]))
    stage.process(cloud, 2)
    assert warnings == ["range_smoothing_skipped"]
    off = PoseStage(PoseCorrector(GroundConfig(lidar_to_base=(0.0, 0.0, HEIGHT, 0.0, 0.0, 0.0))),
                    on_warning=lambda reason, text: warnings.append(reason))
    off.process(no_ring, 1)  # the default: no smoothing, nothing to report
    assert warnings == ["range_smoothing_skipped"]
