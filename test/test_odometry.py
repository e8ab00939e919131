"""Tests of weedseg_ros.core.odometry.PoseHistory: analytic interpolation, typed failures, jumps, pruning."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from weedseg_ros.core.odometry import (
    REASON_EMPTY,
    REASON_GAP,
    REASON_NEWER,
    REASON_OLDER,
    PoseHistory,
)
from weedseg_ros.core.transforms import interpolate_transform, planar_transform, yaw_from_rotation
from weedseg_ros.errors import ConfigError, PoseUnavailableError, StampError, TransformError

MS = 1_000_000
SPEED = 0.8  # m/s along x
TURN = 0.3  # rad/s


def _pose(t_s: float) -> np.ndarray:
    """Planar pose of a robot driving straight at SPEED along x while its heading turns at TURN."""
    return planar_transform(SPEED * t_s, 0.1 * t_s, TURN * t_s)


def _history(n: int = 20, step_ms: int = 20, **kwargs) -> PoseHistory:
    history = PoseHistory(10_000 * MS, **kwargs)
    for i in range(1, n + 1):
        history.add(i * step_ms * MS, _pose(i * step_ms / 1000))
    return history


def test_interpolation_is_exact_for_constant_velocity() -> None:
    history = _history()
    for t_ms in (20.0, 31.0, 47.5, 200.0, 399.9, 400.0):
        T = history.at(int(round(t_ms * MS)))
        np.testing.assert_allclose(T[:3, 3], [SPEED * t_ms / 1000, 0.1 * t_ms / 1000, 0.0], atol=1e-9)
        assert yaw_from_rotation(T[:3, :3]) == pytest.approx(TURN * t_ms / 1000, abs=1e-9)


def test_at_many_matches_at_for_every_stamp_and_keeps_order() -> None:
    history = _history()
    stamps = np.array([390, 25, 25, 100, 21, 399, 20], dtype=np.int64) * MS + 123
    stamps[-1] = 20 * MS
    many = history.at_many(stamps)
    assert many.shape == (stamps.size, 4, 4)
    for stamp, pose in zip(stamps, many):
        np.testing.assert_allclose(pose, history.at(int(stamp)), atol=1e-12)


def test_failures_are_typed_with_reasons() -> None:
    with pytest.raises(PoseUnavailableError) as err:
        PoseHistory(MS * 1000).at(5)
    assert err.value.reason == REASON_EMPTY and not err.value.retry_later
    history = _history()
    with pytest.raises(PoseUnavailableError) as err:
        history.at(19 * MS)
    assert err.value.reason == REASON_OLDER and not err.value.retry_later
    with pytest.raises(PoseUnavailableError) as err:
        history.at(401 * MS)
    assert err.value.reason == REASON_NEWER and err.value.retry_later
    assert history.available(401 * MS) == REASON_NEWER
    assert history.available(300 * MS) is None
    # at_many reports the least recoverable failure among its stamps
    with pytest.raises(PoseUnavailableError) as err:
        history.at_many(np.array([19 * MS, 100 * MS, 401 * MS]))
    assert err.value.reason == REASON_OLDER


def test_gap_larger_than_max_gap_is_refused_but_its_end_samples_are_served() -> None:
    history = PoseHistory(10_000 * MS, max_gap_ns=50 * MS)
    for t_ms in (0, 20, 40, 200, 220):
        history.add(t_ms * MS, _pose(t_ms / 1000))
    np.testing.assert_allclose(history.at(30 * MS), _pose(0.03), atol=1e-9)
    with pytest.raises(PoseUnavailableError) as err:
        history.at(100 * MS)
    assert err.value.reason == REASON_GAP and not err.value.retry_later
    np.testing.assert_allclose(history.at(40 * MS), _pose(0.04), atol=1e-12)
    np.testing.assert_allclose(history.at(200 * MS), _pose(0.2), atol=1e-12)


def test_single_sample_serves_only_its_own_stamp() -> None:
    history = PoseHistory(1000 * MS)
    history.add(50 * MS, _pose(0.05))
    np.testing.assert_allclose(history.at(50 * MS), _pose(0.05))
    with pytest.raises(PoseUnavailableError) as err:
        history.at(51 * MS)
    assert err.value.reason == REASON_NEWER


def test_extrapolation_window() -> None:
    history = _history(max_extrapolation_ns=30 * MS)
    np.testing.assert_allclose(history.at(420 * MS)[:3, 3], [SPEED * 0.42, 0.042, 0.0], atol=1e-9)
    np.testing.assert_allclose(history.at(5 * MS)[:3, 3], [SPEED * 0.005, 0.0005, 0.0], atol=1e-9)
    with pytest.raises(PoseUnavailableError):
        history.at(431 * MS)


def test_duplicate_and_out_of_order_stamps_raise_but_a_clock_jump_clears() -> None:
    history = _history(loop_threshold_ns=100 * MS)
    with pytest.raises(StampError):
        history.add(400 * MS, _pose(0.4))
    with pytest.raises(StampError):
        history.add(390 * MS, _pose(0.39))  # 10 ms back: an out-of-order message, not a loop
    assert len(history) == 20
    result = history.add(5 * MS, _pose(0.0))  # 395 ms back: the bag looped
    assert result.clock_jumped_back and history.clock_jumps == 1
    assert len(history) == 1 and history.oldest_ns == 5 * MS
    assert not history.add(25 * MS, _pose(0.02)).clock_jumped_back


def test_a_lone_far_future_stamp_is_removed_without_wiping_the_history() -> None:
    history = _history(loop_threshold_ns=100 * MS)  # 20 samples, 20..400 ms
    glitched = history.add(3_600_000 * MS, _pose(0.41))  # one message stamped an hour ahead
    assert not glitched.clock_jumped_back and len(history) == 21  # held as a suspect: nothing aged out
    result = history.add(420 * MS, _pose(0.42))  # the next one continues the old timeline
    assert result.glitch_discarded_ns == 3_600_000 * MS and not result.clock_jumped_back
    assert history.glitches == 1 and history.clock_jumps == 0 and history.newest_ns == 420 * MS
    assert len(history) == 21
    np.testing.assert_allclose(history.at(410 * MS), _pose(0.41), atol=1e-9)


def test_a_real_forward_clock_jump_ages_the_old_samples_out() -> None:
    history = _history(loop_threshold_ns=100 * MS)
    history.add(60_000 * MS, _pose(60.0))
    result = history.add(60_020 * MS, _pose(60.02))  # the clock stays ahead: the jump was real
    assert result.glitch_discarded_ns is None and not result.clock_jumped_back
    assert len(history) == 2 and history.oldest_ns == 60_000 * MS


def test_slow_odometry_still_ages_out() -> None:
    history = PoseHistory(10_000 * MS, loop_threshold_ns=1000 * MS)
    for k in range(200):  # 0.5 Hz: every step is "far ahead" of the previous sample
        history.add(k * 2000 * MS, _pose(2.0 * k))
    assert len(history) <= 7 and history.newest_ns == 398_000 * MS


def test_a_backward_jump_after_a_forward_one_beyond_the_old_samples_is_a_clock_jump() -> None:
    history = _history(loop_threshold_ns=100 * MS)
    history.add(60_000 * MS, _pose(60.0))
    result = history.add(10 * MS, _pose(0.01))  # older than everything: a loop, not a glitch
    assert result.clock_jumped_back and result.glitch_discarded_ns is None and len(history) == 1


def test_old_samples_are_pruned_and_buffer_grows_past_its_capacity() -> None:
    history = PoseHistory(100 * MS)
    for i in range(1, 1001):
        history.add(i * MS, _pose(i / 1000))
    assert history.oldest_ns == 900 * MS and history.newest_ns == 1000 * MS and len(history) == 101
    np.testing.assert_array_equal(history.stamps, np.arange(900, 1001) * MS)
    np.testing.assert_allclose(history.at(950 * MS + 500_000), _pose(0.9505), atol=1e-9)
    with pytest.raises(PoseUnavailableError):
        history.at(899 * MS)


def test_odometry_jumps_are_reported() -> None:
    history = PoseHistory(10_000 * MS, jump_translation=0.5, jump_rotation=0.2)
    assert not history.add(1 * MS, planar_transform(0.0, 0.0, 0.0)).odometry_jump
    small = history.add(2 * MS, planar_transform(0.1, 0.0, 0.05))
    assert not small.odometry_jump and small.step_translation == pytest.approx(0.1)
    far = history.add(3 * MS, planar_transform(1.1, 0.0, 0.05))
    assert far.odometry_jump and far.step_translation == pytest.approx(1.0)
    turned = history.add(4 * MS, planar_transform(1.1, 0.0, 0.5))
    assert turned.odometry_jump and turned.step_rotation == pytest.approx(0.45)
    assert history.odometry_jumps == 2 and len(history) == 4


def test_bad_input_is_rejected_with_typed_errors() -> None:
    history = _history()
    with pytest.raises(StampError):
        history.add(1.5e9, _pose(1.5))
    with pytest.raises(StampError):
        history.add(-1, _pose(0.0))
    bad = _pose(0.5)
    bad[0, 0] = 2.0
    with pytest.raises(TransformError):
        history.add(500 * MS, bad)
    nan = _pose(0.5)
    nan[0, 3] = np.nan
    with pytest.raises(TransformError):
        history.add(500 * MS, nan)
    with pytest.raises(StampError):
        history.at_many(np.array([0.1, 0.2]))
    with pytest.raises(StampError):
        history.at_many(np.array([5, -1]))
    with pytest.raises(ConfigError):
        PoseHistory(0)
    with pytest.raises(ConfigError):
        PoseHistory(MS, jump_translation=-1.0)
    assert history.at_many(np.zeros(0, dtype=np.int64)).shape == (0, 4, 4)


@settings(max_examples=80, deadline=None)
@given(
    steps=st.lists(st.integers(1, 80), min_size=1, max_size=25),
    queries=st.lists(st.integers(0, 1200), min_size=1, max_size=40),
    max_gap=st.sampled_from([0, 30, 60]),
    extrapolation=st.sampled_from([0, 15]),
    on_samples=st.booleans(),
)
def test_at_many_and_brackets_agree_with_at_for_arbitrary_histories(steps, queries, max_gap, extrapolation,
                                                                    on_samples) -> None:
    history = PoseHistory(10_000 * MS, max_gap_ns=max_gap * MS, max_extrapolation_ns=extrapolation * MS)
    stamp = 0
    for step in steps:
        stamp += step * MS
        history.add(stamp, _pose(stamp * 1e-9))
    stamps = np.array(queries, dtype=np.int64) * MS
    if on_samples:  # exact sample stamps too (bracket boundaries)
        stamps[: len(steps)] = np.cumsum(steps)[: stamps.size] * MS
    single = []
    for query in stamps:
        try:
            single.append(history.at(int(query)))
        except PoseUnavailableError as err:
            single.append(err.reason)
    failures = [s for s in single if isinstance(s, str)]
    if failures:
        reason = _reason(lambda: history.at_many(stamps))
        assert reason in failures and _reason(lambda: history.brackets(stamps)) == reason
        return
    np.testing.assert_allclose(history.at_many(stamps), np.stack(single), atol=1e-12)
    np.testing.assert_allclose(_bracketed(history, stamps), np.stack(single), atol=1e-12)
    for query, pose in zip(stamps, single):  # constant velocity: interpolation is exact
        np.testing.assert_allclose(pose[:3, 3], _pose(query * 1e-9)[:3, 3], atol=1e-9)


def _bracketed(history: PoseHistory, stamps: np.ndarray) -> np.ndarray:
    """The poses PoseHistory.brackets describes, one 4x4 per stamp."""
    brackets = history.brackets(stamps)
    assert brackets.pair.shape == brackets.alpha.shape == (np.size(stamps),)
    assert brackets.start.shape == brackets.end.shape and brackets.start.shape[0] <= len(history)
    return interpolate_transform(brackets.start[brackets.pair], brackets.end[brackets.pair], brackets.alpha)


def _reason(call) -> str | None:
    try:
        call()
    except PoseUnavailableError as err:
        return err.reason
    return None


def test_brackets_of_one_sample_empty_history_and_no_stamps() -> None:
    history = PoseHistory(1000 * MS)
    assert _reason(lambda: history.brackets([5])) == REASON_EMPTY
    assert history.brackets(np.zeros(0, dtype=np.int64)).pair.shape == (0,)
    history.add(50 * MS, _pose(0.05))
    np.testing.assert_allclose(_bracketed(history, np.full(3, 50 * MS)), np.stack([_pose(0.05)] * 3), atol=1e-15)
    brackets = history.brackets(np.full(3, 50 * MS))
    np.testing.assert_array_equal(brackets.start, brackets.end)  # the sample paired with itself
    assert _reason(lambda: history.brackets([50 * MS, 51 * MS])) == REASON_NEWER
    assert _reason(lambda: history.brackets([49 * MS, 51 * MS])) == REASON_OLDER
    with pytest.raises(StampError):
        history.brackets(np.array([0.5]))
    with pytest.raises(StampError):
        history.brackets([50 * MS, -1])


def test_brackets_extrapolate_exactly_as_far_as_at_many() -> None:
    history = _history(max_extrapolation_ns=15 * MS)  # samples 20..400 ms
    for stamps, reason in (([5 * MS, 415 * MS], None), ([5 * MS - 1, 200 * MS], REASON_OLDER),
                           ([415 * MS + 1, 30 * MS], REASON_NEWER)):
        stamps = np.array(stamps, dtype=np.int64)
        assert _reason(lambda: history.brackets(stamps)) == _reason(lambda: history.at_many(stamps)) == reason
    stamps = np.array([5, 415, 17, 400], dtype=np.int64) * MS
    np.testing.assert_allclose(_bracketed(history, stamps), history.at_many(stamps), atol=1e-12)
    np.testing.assert_allclose(history.brackets(stamps).alpha, [-0.75, 1.75, -0.15, 1.0], atol=1e-12)


def test_brackets_span_only_the_samples_the_stamps_fall_between() -> None:
    history = _history(n=50)  # samples every 20 ms from 20 ms to 1 s
    brackets = history.brackets(np.array([505, 430, 401, 440, 500], dtype=np.int64) * MS)
    np.testing.assert_allclose(brackets.start[:, 0, 3], SPEED * np.arange(0.4, 0.51, 0.02), atol=1e-12)
    np.testing.assert_allclose(brackets.end[:, 0, 3], SPEED * np.arange(0.42, 0.53, 0.02), atol=1e-12)
    np.testing.assert_array_equal(brackets.pair, [5, 1, 0, 1, 4])  # a sample stamp ends the pair before it
    np.testing.assert_allclose(brackets.alpha, [0.25, 0.5, 0.05, 1.0, 1.0], atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(n=st.integers(0, 4), extrapolation_ms=st.sampled_from([0, 15]), offset_ms=st.integers(-120, 160))
def test_awaits_is_exactly_the_retry_later_failures_of_at(n, extrapolation_ms, offset_ms) -> None:
    history = PoseHistory(max_age_ns=10_000 * MS, max_extrapolation_ns=extrapolation_ms * MS)
    for k in range(n):
        history.add(1_000 * MS + k * 20 * MS, _pose(k * 0.02))
    stamp = 1_000 * MS + offset_ms * MS
    try:
        history.at(stamp)
        retry = False
    except PoseUnavailableError as err:
        retry = err.retry_later or err.reason == REASON_EMPTY
    assert history.awaits(stamp) == retry
