"""Stamped odometry poses with interpolation at arbitrary stamps (scan stamps, per-point times).

:class:`PoseHistory` buffers ``T_odom_base`` samples in stamp order and answers "where was the robot at time
t" by interpolating between the two bracketing samples (slerp rotation, lerp translation, see
:func:`weedseg_ros.core.transforms.interpolate_transform`); for many per-point times, :meth:`PoseHistory.brackets`
gives the sample pairs and fractions instead of a 4x4 per stamp.  When it cannot answer it raises
:class:`PoseUnavailableError` whose ``reason`` is one of :data:`REASON_EMPTY`, :data:`REASON_OLDER`,
:data:`REASON_NEWER` or :data:`REASON_GAP`, and whose ``retry_later`` is True only for :data:`REASON_NEWER`
(odometry for that stamp has not arrived yet, so waiting can help; for the other reasons it never will).

A stamp that goes backwards by more than ``loop_threshold_ns`` is a clock jump (a bag played in a loop, a
simulator reset): the history is cleared and the jump is reported in the :class:`PoseAddResult`.  Smaller
backward steps and duplicate stamps are out-of-order messages and raise :class:`StampError`.  A large step
between consecutive poses (wheel slip, relocalisation) is reported as an odometry jump.

A sample stamped more than ``loop_threshold_ns`` after the newest is held as a suspect: the history before it
is kept until the next sample shows which it was.  If that next sample falls back between the two, the
suspect was a single glitched stamp (a driver or clock fault): it is removed and reported
(``glitch_discarded_ns``) instead of wiping the history as a clock jump would.  If the next sample follows it,
the clock really jumped forward and the old samples age out as usual.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from weedseg_ros.core.clock import CLOCK_JUMP_AHEAD_NS, CLOCK_JUMP_NS
from weedseg_ros.core.transforms import check_transform, interpolate_transform, rotation_angle
from weedseg_ros.errors import ConfigError, PoseUnavailableError, StampError

__all__ = [
    "CLOCK_JUMP_NS",
    "PoseHistory",
    "PoseAddResult",
    "PoseBrackets",
    "REASON_EMPTY",
    "REASON_OLDER",
    "REASON_NEWER",
    "REASON_GAP",
]


REASON_EMPTY = "empty history"
REASON_OLDER = "older than history"
REASON_NEWER = "newer than history"
REASON_GAP = "gap larger than max_gap"
# Worst first: when several stamps of at_many fail, the reason reported is the least recoverable one.
_REASON_ORDER = (REASON_EMPTY, REASON_OLDER, REASON_GAP, REASON_NEWER)


def _unavailable(reason: str, message: str) -> PoseUnavailableError:
    """A :class:`PoseUnavailableError` carrying a machine-readable ``reason`` and ``retry_later`` flag."""
    err = PoseUnavailableError(f"{reason}: {message}")
    err.reason = reason  # type: ignore[attr-defined]
    err.retry_later = reason == REASON_NEWER  # type: ignore[attr-defined]
    return err


def _as_stamp(value: object, what: str = "stamp_ns") -> int:
    """``value`` as a non-negative Python int, or :class:`StampError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise StampError(f"{what}={value!r} must be an integer number of nanoseconds")
    stamp = int(value)
    if stamp < 0:
        raise StampError(f"{what}={stamp} is negative")
    return stamp


def _as_duration(value: object, what: str) -> int:
    """A constructor duration (int ns >= 0), or :class:`ConfigError`."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 0:
        raise ConfigError(f"PoseHistory {what}={value!r} must be a non-negative integer number of nanoseconds")
    return int(value)


@dataclasses.dataclass(frozen=True)
class PoseAddResult:
    """What :meth:`PoseHistory.add` noticed about the new sample.

    ``clock_jumped_back``: the stamp went back by more than the loop threshold and the history was cleared
    first.  ``odometry_jump``: the step from the previous pose exceeded a jump threshold (reported only).
    ``step_translation`` (m) and ``step_rotation`` (rad) are that step (0 for the first sample).
    ``glitch_discarded_ns``: the stamp of a lone far-future sample this one showed to be a glitch (it was
    removed; see the module docstring), else None.  ``clock_jumped_ahead``: this sample confirmed a jump ahead
    of more than ``CLOCK_JUMP_AHEAD_NS`` (the samples before the jump were removed).
    """

    clock_jumped_back: bool
    odometry_jump: bool
    step_translation: float
    step_rotation: float
    glitch_discarded_ns: int | None = None
    clock_jumped_ahead: bool = False


@dataclasses.dataclass(frozen=True, eq=False)
class PoseBrackets:
    """Where many stamps fall in a :class:`PoseHistory` (:meth:`PoseHistory.brackets`).

    The pose at stamp ``i`` is ``interpolate_transform(start[pair[i]], end[pair[i]], alpha[i])``, exactly what
    :meth:`PoseHistory.at` returns for it; ``start``/``end`` (P, 4, 4) are the consecutive sample pairs the
    stamps fall between (P is small: the samples a scan's time span covers), ``pair`` (N,) intp, ``alpha`` (N,)
    float64 (outside [0, 1] only within the extrapolation window).  A one-sample history gives one pair of
    that sample with itself.  :func:`weedseg_ros.core.transforms.interpolate_points` applies them to points.
    """

    start: np.ndarray
    end: np.ndarray
    pair: np.ndarray
    alpha: np.ndarray


def _stamp_array(stamps_ns: Sequence[int] | np.ndarray) -> np.ndarray:
    """Query stamps as a flat int64 array, or :class:`StampError` (non-integer or negative)."""
    stamps = np.asarray(stamps_ns)
    if stamps.dtype.kind not in "iu":
        raise StampError(f"stamps must be integer nanoseconds, got dtype {stamps.dtype}")
    stamps = stamps.astype(np.int64).reshape(-1)
    if stamps.size and int(stamps.min()) < 0:
        raise StampError(f"stamps must be non-negative, got {int(stamps.min())}")
    return stamps


class PoseHistory:
    """Time-ordered buffer of ``T_odom_base`` poses with interpolation, gap checks and jump detection.

    ``max_age_ns``: samples older than the newest by more than this are dropped.  ``max_gap_ns``: two samples
    further apart than this are not interpolated between (0 = no limit).  ``max_extrapolation_ns``: stamps this
    far beyond either end are extrapolated from the two end samples instead of refused (default 0: none).
    ``jump_translation`` (m) / ``jump_rotation`` (rad): step between consecutive samples reported as an
    odometry jump (0 = off).  ``loop_threshold_ns``: a backward step larger than this clears the history.
    """

    def __init__(
        self,
        max_age_ns: int,
        max_gap_ns: int = 0,
        *,
        max_extrapolation_ns: int = 0,
        jump_translation: float = 0.0,
        jump_rotation: float = 0.0,
        loop_threshold_ns: int = CLOCK_JUMP_NS,
    ) -> None:
        self.max_age_ns = _as_duration(max_age_ns, "max_age_ns")
        self.max_gap_ns = _as_duration(max_gap_ns, "max_gap_ns")
        self.max_extrapolation_ns = _as_duration(max_extrapolation_ns, "max_extrapolation_ns")
        self.loop_threshold_ns = _as_duration(loop_threshold_ns, "loop_threshold_ns")
        if self.max_age_ns == 0:
            raise ConfigError("PoseHistory max_age_ns must be positive")
        jumps = (jump_translation, jump_rotation)
        if not all(np.isfinite(v) and v >= 0 for v in jumps):
            raise ConfigError(f"PoseHistory jump thresholds {jumps} must be finite and >= 0")
        self.jump_translation = float(jump_translation)
        self.jump_rotation = float(jump_rotation)
        capacity = 64
        self._stamps = np.zeros(capacity, dtype=np.int64)
        self._poses = np.zeros((capacity, 4, 4), dtype=np.float64)
        self._start = 0
        self._end = 0
        self.clock_jumps = 0
        self.odometry_jumps = 0
        self.glitches = 0
        self._suspect = False  # the newest sample jumped forward by more than loop_threshold_ns
        self._suspect_step_ns = 0  # by how much

    # -- buffer ---------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return self._end - self._start

    @property
    def stamps(self) -> np.ndarray:
        """Buffered stamps (int64 ns, increasing); a read-only view."""
        view = self._stamps[self._start:self._end]
        view.flags.writeable = False
        return view

    @property
    def oldest_ns(self) -> int | None:
        return int(self._stamps[self._start]) if len(self) else None

    @property
    def newest_ns(self) -> int | None:
        return int(self._stamps[self._end - 1]) if len(self) else None

    def awaits(self, stamp_ns: int) -> bool:
        """True when :meth:`at` would fail for ``stamp_ns`` only because its odometry has not arrived yet (an
        empty history, or the stamp beyond the newest sample and its extrapolation): the error's ``retry_later``
        or ``REASON_EMPTY``, decided without building it.  A stamp it is False for may still fail otherwise."""
        n = len(self)
        if n == 0:
            return True
        reach = self.max_extrapolation_ns if n > 1 else 0
        return int(stamp_ns) > int(self._stamps[self._end - 1]) + reach

    def clear(self) -> None:
        """Forget every sample (counters are kept)."""
        self._start = self._end = 0
        self._suspect = False

    def keep_timeline(self, stamp_ns: int) -> None:
        """Keep only the samples of ``stamp_ns``'s timeline: another input jumped to it, and this history may hold
        samples of the new timeline already.  A history whose newest sample is more than ``CLOCK_JUMP_NS``
        after the stamp is all of the old timeline (a new one after a jump back would have restarted it):
        cleared; else the samples more than ``CLOCK_JUMP_NS`` before the stamp go (those before a jump ahead)."""
        stamp = int(stamp_ns)
        newest = self.newest_ns
        if newest is None or newest - stamp > CLOCK_JUMP_NS:
            self.clear()
            return
        live = self._stamps[self._start:self._end]
        self._start += int(np.searchsorted(live, stamp - CLOCK_JUMP_NS, side="left"))
        if len(self) < 2:
            self._suspect = False

    def _append(self, stamp: int, pose: np.ndarray) -> None:
        if self._end == self._stamps.shape[0]:
            live = self._end - self._start
            if live * 2 > self._stamps.shape[0]:
                self._stamps = np.concatenate([self._stamps[self._start:self._end], np.zeros_like(self._stamps)])
                self._poses = np.concatenate([self._poses[self._start:self._end], np.zeros_like(self._poses)])
            else:
                self._stamps[:live] = self._stamps[self._start:self._end]
                self._poses[:live] = self._poses[self._start:self._end]
            self._start, self._end = 0, live
        self._stamps[self._end] = stamp
        self._poses[self._end] = pose
        self._end += 1

    def add(self, stamp_ns: int, T_odom_base: np.ndarray) -> PoseAddResult:
        """Append a pose; raise :class:`StampError` on a duplicate/out-of-order stamp, clear on a clock jump."""
        stamp = _as_stamp(stamp_ns)
        pose = check_transform(T_odom_base)
        if pose.shape != (4, 4):
            raise StampError(f"add() takes one 4x4 pose, got shape {pose.shape}")
        jumped_back = False
        glitch = None
        newest = self.newest_ns
        if (self._suspect and newest is not None and newest - stamp > self.loop_threshold_ns
                and len(self) >= 2 and stamp > int(self._stamps[self._end - 2])):
            glitch = newest  # the far-future sample was a lone glitch: forget it, keep the history
            self._end -= 1
            self._suspect = False
            self.glitches += 1
            newest = self.newest_ns
        if newest is not None and stamp <= newest:
            if newest - stamp > self.loop_threshold_ns:
                self.clear()
                self.clock_jumps += 1
                jumped_back = True
            elif stamp == newest:
                raise StampError(f"duplicate odometry stamp {stamp}")
            else:
                raise StampError(f"odometry stamp {stamp} is {newest - stamp} ns older than the newest {newest}")
        jumped_ahead = False
        if self._suspect and newest is not None and stamp > newest and self._suspect_step_ns > CLOCK_JUMP_AHEAD_NS:
            jumped_ahead = True  # confirmed: the samples before the suspect belong to the old timeline
            self._start = self._end - 1
            self.clock_jumps += 1
        step_t = step_r = 0.0
        jump = False
        if len(self):
            previous = self._poses[self._end - 1]
            step_t = float(np.linalg.norm(pose[:3, 3] - previous[:3, 3]))
            step_r = float(rotation_angle(previous[:3, :3].T @ pose[:3, :3]))
            jump = (self.jump_translation > 0 and step_t > self.jump_translation) or (
                self.jump_rotation > 0 and step_r > self.jump_rotation
            )
            self.odometry_jumps += int(jump)
        self._suspect = newest is not None and stamp - newest > self.loop_threshold_ns
        self._suspect_step_ns = stamp - newest if self._suspect else 0
        self._append(stamp, pose)
        # A suspect must not age out the history it may turn out to be a glitch of: age relative to the sample
        # before it (with slow odometry every sample is a suspect, and the history must still age).
        cutoff = (newest if self._suspect else stamp) - self.max_age_ns
        live = self._stamps[self._start:self._end]
        self._start += int(np.searchsorted(live, cutoff, side="left"))
        return PoseAddResult(jumped_back, jump, step_t, step_r, glitch, jumped_ahead)

    # -- queries --------------------------------------------------------------------------------------------
    def _brackets(self, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For each of (one or more) stamps: the index of the sample before it (interpolation runs from there
        to the next one; 0 for a one-sample history), the fraction alpha, and a failure-reason code (-1 = ok)."""
        live = self._stamps[self._start:self._end]
        n = live.shape[0]
        if n == 0:
            raise _unavailable(REASON_EMPTY, "no odometry received yet")
        reason = np.full(stamps.shape, -1, dtype=np.int8)
        if n == 1:
            ok = stamps == live[0]
            reason[~ok & (stamps < live[0])] = _REASON_ORDER.index(REASON_OLDER)
            reason[~ok & (stamps > live[0])] = _REASON_ORDER.index(REASON_NEWER)
            return np.zeros(stamps.shape, dtype=np.intp), np.zeros(stamps.shape), reason
        earliest, latest = int(stamps.min()), int(stamps.max())
        # Searching only the samples around [earliest, latest] gives the same brackets as searching them all.
        first = min(max(int(np.searchsorted(live, earliest, side="left")) - 1, 0), n - 2)
        last = min(max(int(np.searchsorted(live, latest, side="left")), 1), n - 1)
        window = live[first:last + 1]
        lower = np.searchsorted(window, stamps, side="left")
        np.clip(lower, 1, window.shape[0] - 1, out=lower)
        lower -= 1
        offset = np.take(window, lower)  # t0, then stamp - t0
        np.subtract(stamps, offset, out=offset)
        span = np.take(np.diff(window), lower)  # t1 - t0
        alpha = np.true_divide(offset, span)  # both as float64
        if earliest < live[0] - self.max_extrapolation_ns:
            reason[stamps < live[0] - self.max_extrapolation_ns] = _REASON_ORDER.index(REASON_OLDER)
        if latest > live[-1] + self.max_extrapolation_ns:
            reason[stamps > live[-1] + self.max_extrapolation_ns] = _REASON_ORDER.index(REASON_NEWER)
        if self.max_gap_ns > 0 and np.any(np.diff(window) > self.max_gap_ns):
            inside = (stamps > live[0]) & (stamps < live[-1]) & (offset != 0) & (offset != span)
            reason[inside & (span > self.max_gap_ns)] = _REASON_ORDER.index(REASON_GAP)
        lower += first
        return lower, alpha, reason

    def _raise_for(self, stamps: np.ndarray, reason: np.ndarray) -> None:
        bad = reason >= 0
        if not np.any(bad):
            return
        worst = int(reason[bad].min())
        example = int(stamps[reason == worst].min())
        raise _unavailable(
            _REASON_ORDER[worst],
            f"stamp {example} (history {self.oldest_ns}..{self.newest_ns}, {int(bad.sum())} of {bad.size} stamps)",
        )

    def at(self, stamp_ns: int) -> np.ndarray:
        """Interpolated 4x4 ``T_odom_base`` at ``stamp_ns``; :class:`PoseUnavailableError` if not possible."""
        stamps = np.asarray([_as_stamp(stamp_ns)], dtype=np.int64)
        lower, alpha, reason = self._brackets(stamps)
        self._raise_for(stamps, reason)
        poses = self._poses[self._start:self._end]
        if len(self) == 1:
            return poses[0].copy()
        index = int(lower[0])
        return interpolate_transform(poses[index], poses[index + 1], float(alpha[0]))

    def at_many(self, stamps_ns: Sequence[int] | np.ndarray) -> np.ndarray:
        """Poses ``(N, 4, 4)`` at many stamps (per-point times); interpolates each distinct stamp once.

        Raises :class:`PoseUnavailableError` if any stamp cannot be served (``reason`` = the least
        recoverable failure among them).
        """
        stamps = _stamp_array(stamps_ns)
        if stamps.size == 0:
            return np.zeros((0, 4, 4))
        unique, inverse = np.unique(stamps, return_inverse=True)
        lower, alpha, reason = self._brackets(unique)
        self._raise_for(unique, reason)
        poses = self._poses[self._start:self._end]
        if len(self) == 1:
            out = np.broadcast_to(poses[0], (unique.size, 4, 4))
        else:
            out = interpolate_transform(poses[lower], poses[lower + 1], alpha)
        return np.ascontiguousarray(out[inverse.reshape(-1)])

    def brackets(self, stamps_ns: Sequence[int] | np.ndarray) -> PoseBrackets:
        """The sample pairs and fractions of many stamps (per-point times), see :class:`PoseBrackets`.

        Nothing is sorted or deduplicated: cost is linear in the stamps.  Raises :class:`PoseUnavailableError`
        exactly when :meth:`at_many` would for the same stamps, with the same ``reason``.
        """
        stamps = _stamp_array(stamps_ns)
        if stamps.size == 0:
            return PoseBrackets(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), np.zeros(0, dtype=np.intp), np.zeros(0))
        lower, alpha, reason = self._brackets(stamps)
        self._raise_for(stamps, reason)
        poses = self._poses[self._start:self._end]
        if len(self) == 1:
            return PoseBrackets(poses[:1].copy(), poses[:1].copy(), lower, alpha)
        first, last = int(lower.min()), int(lower.max())
        lower -= first
        return PoseBrackets(poses[first:last + 1].copy(), poses[first + 1:last + 2].copy(), lower, alpha)

    def available(self, stamp_ns: int) -> str | None:
        """None if :meth:`at` would succeed for ``stamp_ns``, else the reason it would fail."""
        try:
            self.at(stamp_ns)
        except PoseUnavailableError as err:
            return err.reason  # type: ignore[attr-defined]
        return None
