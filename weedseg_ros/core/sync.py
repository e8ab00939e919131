"""Approximate-time synchronisation of 2..9 message streams, with the C++ message_filters semantics.

The policy (Willow Garage's ``ApproximateTime``, the one with guarantees — the Python
``ApproximateTimeSynchronizer`` of message_filters is a greedy slop matcher) emits sets holding one
message per input such that

* every message is used at most once, and sets come out in time order;
* a set is emitted only once it is provably *minimal*: no set that could still be formed from messages
  received so far or later has a smaller spread (``max stamp - min stamp``), where a later set is
  penalised by ``age_penalty`` per unit of how much later it ends;
* optimality is proved as early as possible from the *inter-message lower bounds* (the least time
  between two messages of one input, i.e. ``1 / max rate``): an input with no queued message gets the
  *virtual* stamp ``max(last stamp + lower bound, pivot time)``, the earliest it could still deliver;
* sets spreading more than ``max_interval_ns`` are never formed.

Terminology used below (as in the C++ code): the *pivot* is the input whose head is the latest head
when a candidate is first formed; all later candidates for that pivot include that same pivot message.
Messages examined but not (yet) part of the candidate are moved from the input's deque to its *past*
list so the search can go on; they are put back (or discarded as superseded) when the search ends.

Out-of-order stamps: the C++ policy only logs a warning and then silently loses its guarantees.  Here a
message whose stamp is older than the newest stamp already accepted on that input is *rejected*
(``out_of_order="drop"``: counted and reported through ``on_drop``; ``"raise"``: :class:`StampError`).
Equal stamps on one input are accepted (as in C++).  After a clock jump back (bag loop, simulation
reset) call :meth:`ApproximateTimePolicy.reset`.  A message closer to its predecessor than the
declared lower bound is accepted but counted in ``stats["lower_bound_violations"]``, because the
optimality proof may then be wrong (C++ warns once).

Pure Python: at sensor rates the work per message is a few comparisons on at most ``queue_size``
messages per input.
"""

from __future__ import annotations

import math
from collections import deque
from fractions import Fraction
from typing import Any, Callable, Sequence

from weedseg_ros.errors import ConfigError, StampError

__all__ = [
    "ApproximateTimePolicy",
    "DROP_QUEUE_OVERFLOW",
    "DROP_SUPERSEDED",
    "DROP_INTERVAL_TOO_LONG",
    "DROP_PIVOT_HAD_DROPS",
    "DROP_OUT_OF_ORDER",
    "DROP_RESET",
]

MIN_INPUTS = 2
MAX_INPUTS = 9

# Why a message left the policy without being part of an emitted set (the ``reason`` given to on_drop).
DROP_QUEUE_OVERFLOW = "queue_overflow"  # its input held more than queue_size messages: the oldest goes
DROP_SUPERSEDED = "superseded"  # older than a better candidate that was found: can never be used
DROP_INTERVAL_TOO_LONG = "interval_too_long"  # the oldest head, and the heads span > max_interval_ns
DROP_PIVOT_HAD_DROPS = "pivot_had_drops"  # oldest head while the would-be pivot input lost messages
DROP_OUT_OF_ORDER = "out_of_order"  # stamp older than the newest accepted on the same input
DROP_RESET = "reset"  # still queued when reset() was called

DropCallback = Callable[[int, int, Any, str], None]

_Entry = tuple[int, Any]  # (stamp_ns, item)


def _first_min_index(times: Sequence[int | float]) -> int:
    """Index of the earliest time; ties go to the lowest input index (as C++)."""
    best = 0
    for i in range(1, len(times)):
        if times[i] < times[best]:
            best = i
    return best


def _last_max_index(times: Sequence[int | float]) -> int:
    """Index of the latest time; ties go to the highest input index (as C++)."""
    best = 0
    for i in range(1, len(times)):
        if times[i] >= times[best]:
            best = i
    return best


class ApproximateTimePolicy:
    """Match messages of ``num_inputs`` streams into minimal-spread sets (C++ ApproximateTime policy).

    ``add(index, stamp_ns, item)`` returns the sets (tuples of items, ordered by input index) that
    became final with this message, oldest first.  ``on_drop(index, stamp_ns, item, reason)`` is
    called for every message that leaves the policy unmatched; ``stats`` counts them.
    """

    def __init__(
        self,
        num_inputs: int,
        queue_size: int,
        max_interval_ns: int | None = None,
        age_penalty: float = 0.1,
        lower_bounds_ns: Sequence[int] | None = None,
        *,
        on_drop: DropCallback | None = None,
        out_of_order: str = "drop",
    ) -> None:
        if isinstance(num_inputs, bool) or not isinstance(num_inputs, int):
            raise ConfigError(f"num_inputs={num_inputs!r} must be an int")
        if not MIN_INPUTS <= num_inputs <= MAX_INPUTS:
            raise ConfigError(f"num_inputs={num_inputs} must be in {MIN_INPUTS}..{MAX_INPUTS}")
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ConfigError(f"queue_size={queue_size!r} must be an int >= 1 (2 or more recommended)")
        if max_interval_ns is not None and (
            isinstance(max_interval_ns, bool) or not isinstance(max_interval_ns, int) or max_interval_ns < 0
        ):
            raise ConfigError(f"max_interval_ns={max_interval_ns!r} must be None or an int >= 0")
        if isinstance(age_penalty, bool) or not isinstance(age_penalty, (int, float)):
            raise ConfigError(f"age_penalty={age_penalty!r} must be a number")
        if not (0.0 <= float(age_penalty) < float("inf")):
            raise ConfigError(f"age_penalty={age_penalty!r} must be finite and >= 0")
        if lower_bounds_ns is None:
            bounds = [0] * num_inputs
        else:
            bounds = list(lower_bounds_ns)
            if len(bounds) != num_inputs:
                raise ConfigError(f"lower_bounds_ns has {len(bounds)} values for {num_inputs} inputs")
            for b in bounds:
                if isinstance(b, bool) or not isinstance(b, int) or b < 0:
                    raise ConfigError(f"lower_bounds_ns={bounds!r} must hold ints >= 0")
        if out_of_order not in ("drop", "raise"):
            raise ConfigError(f"out_of_order={out_of_order!r} must be 'drop' or 'raise'")

        self.num_inputs = num_inputs
        self.queue_size = queue_size
        self.max_interval_ns = max_interval_ns
        self.age_penalty = float(age_penalty)
        self._age_scale = Fraction(1.0 + self.age_penalty)  # the double C++ multiplies by, exactly
        self.lower_bounds_ns = tuple(bounds)
        self.on_drop = on_drop
        self.out_of_order = out_of_order
        self._new_counters()
        self._clear_state()

    # ------------------------------------------------------------------ public

    def add(self, index: int, stamp_ns: int, item: Any) -> list[tuple[Any, ...]]:
        """Queue ``item`` stamped ``stamp_ns`` on input ``index``; return the sets this made final.

        Raises :class:`ConfigError` for an index outside ``0..num_inputs-1`` and :class:`StampError`
        for a stamp that is not a non-negative integer (or is out of order with ``out_of_order="raise"``).
        """
        index = self._check_index(index)
        stamp_ns = self._check_stamp(stamp_ns)
        newest = self._newest[index]
        if newest is not None and stamp_ns < newest:
            self._stats["out_of_order"][index] += 1
            if self.out_of_order == "raise":
                raise StampError(
                    f"input {index}: stamp {stamp_ns} ns is older than the previous one ({newest} ns)"
                )
            self._drop(index, (stamp_ns, item), DROP_OUT_OF_ORDER)
            return []
        if newest is not None and stamp_ns - newest < self.lower_bounds_ns[index]:
            self._stats["lower_bound_violations"][index] += 1
        self._newest[index] = stamp_ns
        self._stats["received"][index] += 1

        emitted: list[tuple[Any, ...]] = []
        queue = self._queues[index]
        queue.append((stamp_ns, item))
        if all(self._queues):
            self._process(emitted)
        # During processing this input may have held queue_size + 1 messages (as in C++).
        if len(queue) + len(self._past[index]) > self.queue_size:
            self._restore_all_past()
            self._drop(index, queue.popleft(), DROP_QUEUE_OVERFLOW)
            self._pivot_had_drops[index] = True
            if self._pivot is not None:
                self._forget_candidate()
                self._process(emitted)
        return emitted

    def reset(self) -> None:
        """Forget every queued message (reported as dropped) and the per-input stamp order."""
        for index in range(self.num_inputs):
            for entry in list(self._past[index]) + list(self._queues[index]):
                self._drop(index, entry, DROP_RESET)
        self._clear_state()

    @property
    def stats(self) -> dict[str, Any]:
        """Counters for diagnostics (a copy).

        Per-input lists: ``received`` (accepted), ``dropped`` (left unmatched, any reason),
        ``out_of_order`` (rejected), ``lower_bound_violations``, ``queued`` (held now).  Totals:
        ``emitted`` (sets), ``dropped_total``, ``dropped_by_reason`` ({reason: count}).  At any time
        ``received == used in emitted sets + dropped - out_of_order + queued`` per input.
        """
        out: dict[str, Any] = {k: list(v) for k, v in self._stats.items()}
        out["emitted"] = self._emitted
        out["dropped_total"] = sum(self._stats["dropped"])
        out["dropped_by_reason"] = dict(self._dropped_by_reason)
        out["queued"] = [len(q) + len(p) for q, p in zip(self._queues, self._past)]
        return out

    # ------------------------------------------------------------------ checks

    def _check_index(self, index: int) -> int:
        if isinstance(index, bool) or not hasattr(index, "__index__"):
            raise ConfigError(f"input index {index!r} must be an int")
        index = int(index.__index__())
        if not 0 <= index < self.num_inputs:
            raise ConfigError(f"input index {index} is outside 0..{self.num_inputs - 1}")
        return index

    @staticmethod
    def _check_stamp(stamp_ns: int) -> int:
        if isinstance(stamp_ns, bool) or not hasattr(stamp_ns, "__index__"):
            raise StampError(f"stamp {stamp_ns!r} must be an integer number of nanoseconds")
        stamp_ns = int(stamp_ns.__index__())
        if stamp_ns < 0:
            raise StampError(f"stamp {stamp_ns} ns is negative")
        return stamp_ns

    # ------------------------------------------------------------------ state

    def _new_counters(self) -> None:
        n = self.num_inputs
        self._stats = {
            "received": [0] * n,
            "dropped": [0] * n,
            "out_of_order": [0] * n,
            "lower_bound_violations": [0] * n,
        }
        self._dropped_by_reason: dict[str, int] = {}
        self._emitted = 0

    def _clear_state(self) -> None:
        n = self.num_inputs
        self._queues: list[deque[_Entry]] = [deque() for _ in range(n)]
        self._past: list[list[_Entry]] = [[] for _ in range(n)]
        self._newest: list[int | None] = [None] * n
        # True while an input has lost a message to overflow and no later head proved it harmless.
        self._pivot_had_drops = [False] * n
        self._candidate: tuple[Any, ...] | None = None
        self._candidate_start = 0
        self._candidate_end = 0
        self._pivot: int | None = None
        self._pivot_time = 0

    def _drop(self, index: int, entry: _Entry, reason: str) -> None:
        self._stats["dropped"][index] += 1
        self._dropped_by_reason[reason] = self._dropped_by_reason.get(reason, 0) + 1
        if self.on_drop is not None:
            self.on_drop(index, entry[0], entry[1], reason)

    def _move_head_to_past(self, index: int) -> None:
        self._past[index].append(self._queues[index].popleft())

    def _restore_past(self, index: int, count: int | None = None) -> None:
        """Put the last ``count`` (default: all) past messages of ``index`` back in front of its deque."""
        past = self._past[index]
        count = len(past) if count is None else count
        for _ in range(count):
            self._queues[index].appendleft(past.pop())

    def _restore_all_past(self) -> None:
        for index in range(self.num_inputs):
            self._restore_past(index)

    def _forget_candidate(self) -> None:
        self._candidate = None
        self._pivot = None

    def _take_heads_as_candidate(self, start: int, end: int) -> None:
        """The heads become the candidate; everything in ``past`` is older, so it can never be used."""
        self._candidate = tuple(q[0][1] for q in self._queues)
        self._candidate_start = start
        self._candidate_end = end
        for index in range(self.num_inputs):
            for entry in self._past[index]:
                self._drop(index, entry, DROP_SUPERSEDED)
            self._past[index].clear()

    def _emit_candidate(self, emitted: list[tuple[Any, ...]]) -> None:
        """Output the candidate and remove its messages (the head of each restored deque)."""
        emitted.append(self._candidate)
        self._emitted += 1
        self._forget_candidate()
        for index in range(self.num_inputs):
            self._restore_past(index)
            self._queues[index].popleft()

    def _aged(self, end_time: int | float) -> int | float:
        """How much a set ending at ``end_time`` is penalised against the candidate's end.

        As C++ (``rclcpp::Duration * double``): the product of the ns difference and ``1 + age_penalty`` (as a
        double) truncated to whole ns, computed exactly, so ties break as upstream does (e.g. 5 s * 1.2 is
        5999999999 ns there, not 6 s).
        """
        difference = end_time - self._candidate_end
        if isinstance(difference, int):
            return math.trunc(Fraction(difference) * self._age_scale)
        return difference * (1.0 + self.age_penalty)

    def _virtual_times(self) -> list[int]:
        """Head stamps; an empty input gets the earliest stamp it could still deliver (>= pivot time)."""
        times = []
        for index in range(self.num_inputs):
            queue = self._queues[index]
            if queue:
                times.append(queue[0][0])
            else:
                earliest = self._past[index][-1][0] + self.lower_bounds_ns[index]
                times.append(max(earliest, self._pivot_time))
        return times

    # ------------------------------------------------------------------ the policy

    def _process(self, emitted: list[tuple[Any, ...]]) -> None:
        """Advance the candidate search while every input has a queued message."""
        while all(self._queues):
            heads = [q[0][0] for q in self._queues]
            end_index = _last_max_index(heads)
            start_index = _first_min_index(heads)
            end_time, start_time = heads[end_index], heads[start_index]
            for index in range(self.num_inputs):
                if index != end_index:
                    # No message this input dropped could have beaten the ones we hold now.
                    self._pivot_had_drops[index] = False

            if self._pivot is None:
                if self.max_interval_ns is not None and end_time - start_time > self.max_interval_ns:
                    self._drop(start_index, self._queues[start_index].popleft(), DROP_INTERVAL_TOO_LONG)
                    continue
                if self._pivot_had_drops[end_index]:
                    self._drop(start_index, self._queues[start_index].popleft(), DROP_PIVOT_HAD_DROPS)
                    continue
                self._take_heads_as_candidate(start_time, end_time)
                self._pivot = end_index
                self._pivot_time = end_time
                self._move_head_to_past(start_index)
            else:
                if self._aged(end_time) < start_time - self._candidate_start:
                    self._take_heads_as_candidate(start_time, end_time)  # better; same pivot
                self._move_head_to_past(start_index)

            if start_index == self._pivot:
                # Every candidate containing the pivot message has been examined.
                self._emit_candidate(emitted)
            elif self._aged(end_time) >= self._pivot_time - self._candidate_start:
                # Any later candidate spans [pivot time, end_time] at least: already no better.
                self._emit_candidate(emitted)
            elif not all(self._queues):
                self._prove_with_lower_bounds(emitted)

    def _prove_with_lower_bounds(self, emitted: list[tuple[Any, ...]]) -> None:
        """Try to prove the candidate optimal using virtual stamps of the empty inputs; undo if not."""
        moves = [0] * self.num_inputs
        while True:
            times = self._virtual_times()
            end_index = _last_max_index(times)
            start_index = _first_min_index(times)
            aged = self._aged(times[end_index])
            if aged >= self._pivot_time - self._candidate_start:
                self._emit_candidate(emitted)  # also restores the virtual moves
                return
            if aged < times[start_index] - self._candidate_start or not self._queues[start_index]:
                # An optimistic future candidate could still beat ours: wait for more messages.
                # (The second test only guards against float rounding; C++ asserts it is unreachable.)
                for index in range(self.num_inputs):
                    self._restore_past(index, moves[index])
                return
            self._move_head_to_past(start_index)
            moves[start_index] += 1
