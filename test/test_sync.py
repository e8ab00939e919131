"""ApproximateTimePolicy: the scenarios of the upstream C++ tests, re-derived by hand from the policy.

Each scenario feeds (stamp, input, name) triples in arrival order and checks *which call* emitted
*which set*; the upstream tests only check the final list, so this is stricter.  The derivations are
in the comments: heads = the front stamp of each input's deque, ``end``/``start`` = latest/earliest
head, aged(t) = (t - candidate_end) * 1.1 with the default age penalty 0.1.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from weedseg_ros.core.sync import ApproximateTimePolicy
from weedseg_ros.errors import ConfigError, StampError

S = 1_000_000_000  # one second in ns, as the upstream tests' unit


def feed(policy: ApproximateTimePolicy, inputs):
    """Return [(name of the message whose add() emitted, emitted set of names), ...]."""
    out = []
    for stamp, index, name in inputs:
        for emitted in policy.add(index, stamp * S, name):
            out.append((name, emitted))
    return out


def test_exact_match_emits_on_the_second_message():
    # Equal stamps: spread 0 can never be beaten, so each pair is final as soon as it exists.
    policy = ApproximateTimePolicy(2, 10)
    inputs = [(0, 0, "a"), (0, 1, "A"), (3, 0, "b"), (3, 1, "B"), (6, 0, "c"), (6, 1, "C")]
    assert feed(policy, inputs) == [("A", ("a", "A")), ("B", ("b", "B")), ("C", ("c", "C"))]
    assert policy.stats["dropped_total"] == 0


def test_perfect_match_waits_for_the_next_message_of_the_other_input():
    # a0 A1: candidate (a,A), pivot B, spread 1; a next A-message could be closer -> wait.
    # b3: heads b3 A1, aged(3)=2.2 >= 1 -> not better; A (the pivot) becomes start -> emit (a,A).
    # B4: candidate (b,B), wait; c6 emits (b,B); C7 leaves (c,C) pending.
    policy = ApproximateTimePolicy(2, 10)
    inputs = [(0, 0, "a"), (1, 1, "A"), (3, 0, "b"), (4, 1, "B"), (6, 0, "c"), (7, 1, "C")]
    assert feed(policy, inputs) == [("b", ("a", "A")), ("c", ("b", "B"))]
    assert policy.stats["queued"] == [1, 1]


def test_imperfect_match_skips_messages_that_have_a_better_partner():
    # x2 proves (a,A) (aged(2)=1.1 >= 1).  B5: candidate (x,B) spread 3, then (b,B) spread 2 replaces
    # it (x superseded).  c6: heads c6 B5, aged(6)=1.1 < 5-3=2 -> (c,B) is better (b superseded) and
    # the pivot B is start -> emit (c,B).
    dropped = []
    policy = ApproximateTimePolicy(2, 10, on_drop=lambda i, t, item, why: dropped.append((item, why)))
    inputs = [(0, 0, "a"), (1, 1, "A"), (2, 0, "x"), (3, 0, "b"), (5, 1, "B"), (6, 0, "c"), (7, 1, "C")]
    assert feed(policy, inputs) == [("x", ("a", "A")), ("c", ("c", "B"))]
    assert dropped == [("x", "superseded"), ("b", "superseded")]


def test_acceleration():
    # a0 A7: candidate (a,A) spread 7.  b12: aged(12)=5.5 < 7 -> (b,A) better, a dropped, emit.
    # B15 c17: candidate (c,B) pivot c; C18: aged(18)=1.1 < 17-15=2 -> (c,C) better, emit.
    policy = ApproximateTimePolicy(2, 10)
    inputs = [(0, 0, "a"), (7, 1, "A"), (12, 0, "b"), (15, 1, "B"), (17, 0, "c"), (18, 1, "C")]
    assert feed(policy, inputs) == [("b", ("b", "A")), ("C", ("c", "C"))]
    assert policy.stats["dropped"] == [1, 1]


DROPPED_INPUTS = [
    (0, 0, "a"), (1, 1, "A"), (3, 1, "B"), (4, 0, "b"), (7, 1, "C"),
    (8, 0, "c"), (10, 0, "d"), (11, 1, "D"), (13, 0, "e"), (14, 1, "E"),
]


def test_dropped_messages_queue_size_one():
    # B3 overflows input 1: A dropped, input 1 "has dropped" -> it may not be pivot; the search
    # restarts: heads a0 B3, end is B -> a dropped.  b4 C7 give (b,B) at C7.  d10 overflows input 0
    # (c dropped), restart: heads d10 C7, end d has drops -> C dropped.  D11 e13 give (d,D) at e13.
    dropped = []
    policy = ApproximateTimePolicy(2, 1, on_drop=lambda i, t, item, why: dropped.append((item, why)))
    assert feed(policy, DROPPED_INPUTS) == [("C", ("b", "B")), ("e", ("d", "D"))]
    assert dropped == [
        ("A", "queue_overflow"), ("a", "pivot_had_drops"),
        ("c", "queue_overflow"), ("C", "pivot_had_drops"),
    ]
    stats = policy.stats
    assert stats["dropped_by_reason"] == {"queue_overflow": 2, "pivot_had_drops": 2}
    assert stats["dropped"] == [2, 2] and stats["dropped_total"] == 4
    assert stats["received"] == [5, 5] and stats["emitted"] == 2


def test_dropped_messages_queue_size_two_is_just_enough():
    # Nothing overflows; b4 emits (a,A), C7 emits (b,B), D11 emits (c,C), e13 emits (d,D).
    policy = ApproximateTimePolicy(2, 2)
    assert feed(policy, DROPPED_INPUTS) == [
        ("b", ("a", "A")), ("C", ("b", "B")), ("D", ("c", "C")), ("e", ("d", "D")),
    ]
    assert policy.stats["dropped_total"] == 0


def test_long_queue():
    # Queue 5: f..i each push the oldest of input 0 out (a..d).  j3: heads e4 j3, the would-be pivot
    # (input 0) has drops -> j dropped.  k..n push out e..h.  o10: candidate (i,o), improved to (k,o)
    # then (l,o) whose spread 0 is final -> emitted by o; i and k superseded.
    dropped = []
    policy = ApproximateTimePolicy(2, 5, on_drop=lambda i, t, item, why: dropped.append((item, why)))
    letters = "abcdefghi"
    inputs = [(t, 0, letters[t]) for t in range(9)] + [(3, 1, "j")]
    inputs += [(9, 0, "k"), (10, 0, "l"), (11, 0, "m"), (12, 0, "n"), (10, 1, "o"), (13, 0, "p")]
    assert feed(policy, inputs) == [("o", ("l", "o"))]
    assert dropped == (
        [(name, "queue_overflow") for name in "abcd"]
        + [("j", "pivot_had_drops")]
        + [(name, "queue_overflow") for name in "efgh"]
        + [("i", "superseded"), ("k", "superseded")]
    )
    assert policy.stats["queued"] == [3, 0]  # m, n, p


def test_double_publish_emits_two_sets_from_one_message():
    # b3 proves (a,A) and, with B3 already queued, (b,B) of spread 0 is final at once.
    policy = ApproximateTimePolicy(2, 10)
    emitted = [policy.add(i, t * S, name) for t, i, name in [(0, 0, "a"), (1, 1, "A"), (3, 1, "B")]]
    assert emitted == [[], [], []]
    assert policy.add(0, 3 * S, "b") == [("a", "A"), ("b", "B")]


FOUR_INPUTS = [
    (0, 0, "a"), (1, 1, "b"), (2, 2, "c"), (3, 3, "d"), (5, 0, "e"), (5, 3, "f"), (6, 1, "g"),
    (6, 2, "h"), (8, 0, "i"), (9, 1, "j"), (10, 2, "k"), (11, 3, "l"), (10, 0, "m"), (13, 0, "n"),
    (14, 1, "o"),
]


def test_four_topics():
    # d3: candidate (a,b,c,d) spread 3, pivot d.  g6: heads e5 g6 c2 d3, aged(6)=3.3 >= 3 -> emit.
    # h6: candidate (e,g,h,f) spread 1; i8: aged(8)=2.2 >= 1 -> emit.  l11: candidate (i,j,k,l);
    # m10 makes (m,j,k,l) (spread 2) better, i superseded; o14: aged(14)=3.3 >= 2 -> emit.
    policy = ApproximateTimePolicy(4, 10)
    assert feed(policy, FOUR_INPUTS) == [
        ("g", ("a", "b", "c", "d")), ("i", ("e", "g", "h", "f")), ("o", ("m", "j", "k", "l")),
    ]
    assert policy.stats["dropped_by_reason"] == {"superseded": 1}


def test_early_publish():
    # e7 arrives on input 0 long after a0: aged(7)=4.4 >= pivot(3) - start(0) -> emit at once,
    # without waiting for more messages on b, c, d.
    policy = ApproximateTimePolicy(4, 10)
    inputs = [(0, 0, "a"), (1, 1, "b"), (2, 2, "c"), (3, 3, "d"), (7, 0, "e")]
    assert feed(policy, inputs) == [("e", ("a", "b", "c", "d"))]


RATE_INPUTS = [(0, 0, "a"), (1, 1, "A"), (3, 0, "b"), (4, 1, "B"), (6, 0, "c"), (7, 1, "C")]


def test_rate_bound_too_small_to_prove_anything():
    # Bound 1.5 on input 0: at A1 the virtual stamp of input 0 is max(0+1.5, 1)=1.5; aged(1.5)=0.55
    # < 1-0: a next a-message at 1.5 could make a spread 0.5 set -> still wait (the upstream diagram
    # draws this output early, but its assertion only checks the final list, which agrees).
    policy = ApproximateTimePolicy(2, 10, lower_bounds_ns=[3 * S // 2, 0])
    assert feed(policy, RATE_INPUTS) == [("b", ("a", "A")), ("c", ("b", "B"))]


def test_rate_bound_proves_optimality_early():
    # Bound 2: virtual a-stamp 2, aged(2)=1.1 >= pivot(1) - start(0) -> (a,A) is final at A1.
    policy = ApproximateTimePolicy(2, 10, lower_bounds_ns=[2 * S, 0])
    assert feed(policy, RATE_INPUTS) == [("A", ("a", "A")), ("B", ("b", "B")), ("C", ("c", "C"))]


def greedy_slop_match(inputs, slop):
    """The greedy rule of a slop matcher: emit as soon as every input has a message within slop."""
    queues: list[list[tuple[int, str]]] = [[], []]
    out = []
    for stamp, index, name in inputs:
        queues[index].append((stamp, name))
        other = queues[1 - index]
        near = [m for m in other if abs(m[0] - stamp) <= slop]
        if near:
            best = min(near, key=lambda m: abs(m[0] - stamp))
            other.remove(best)
            queues[index].remove((stamp, name))
            pair = [None, None]
            pair[index], pair[1 - index] = name, best[1]
            out.append(tuple(pair))
    return out


def test_differs_from_a_greedy_slop_matcher():
    # a0 and B400ms match within a 500 ms slop, so a greedy matcher emits (a,B) at once; the policy
    # waits, and a' at 450 ms then gives the provably best pair (a',B) with a 50 ms spread.
    ms = 1_000_000
    inputs = [(0, 0, "a"), (400 * ms, 1, "B"), (450 * ms, 0, "a'")]
    assert greedy_slop_match(inputs, 500 * ms) == [("a", "B")]
    policy = ApproximateTimePolicy(2, 10)
    emitted = [s for stamp, index, name in inputs for s in policy.add(index, stamp, name)]
    assert emitted == [("a'", "B")]
    assert policy.stats["dropped_by_reason"] == {"superseded": 1}


def test_max_interval_drops_the_oldest_head():
    dropped = []
    policy = ApproximateTimePolicy(2, 10, max_interval_ns=2 * S, on_drop=lambda *a: dropped.append(a))
    assert policy.add(0, 0, "a") == []
    assert policy.add(1, 5 * S, "A") == []  # spread 5 s > 2 s: a can never be used
    assert dropped == [(0, 0, "a", "interval_too_long")]
    assert policy.add(0, 5 * S, "b") == [("b", "A")]


def test_out_of_order_stamps_are_dropped_or_raise():
    dropped = []
    policy = ApproximateTimePolicy(2, 10, on_drop=lambda *a: dropped.append(a))
    policy.add(0, 5 * S, "late")
    assert policy.add(0, 4 * S, "older") == []
    assert dropped == [(0, 4 * S, "older", "out_of_order")]
    assert policy.stats["out_of_order"] == [1, 0] and policy.stats["received"] == [1, 0]
    policy.add(0, 5 * S, "equal stamp is accepted")
    assert policy.stats["received"] == [2, 0]
    strict = ApproximateTimePolicy(2, 10, out_of_order="raise")
    strict.add(1, 5 * S, "x")
    with pytest.raises(StampError):
        strict.add(1, 5 * S - 1, "y")


def test_reset_forgets_queued_messages_and_stamp_order():
    dropped = []
    policy = ApproximateTimePolicy(2, 10, on_drop=lambda i, t, item, why: dropped.append((item, why)))
    policy.add(0, 0, "a")
    policy.add(1, S, "A")  # (a, A) is pending, a is in the past list
    policy.reset()
    assert sorted(dropped) == [("A", "reset"), ("a", "reset")]
    assert policy.stats["queued"] == [0, 0]
    assert policy.add(0, 0, "b") == [] and policy.add(1, 0, "B") == [("b", "B")]  # clock went back


def test_lower_bound_violations_are_counted():
    policy = ApproximateTimePolicy(2, 10, lower_bounds_ns=[S, 0])
    policy.add(0, 0, "a")
    policy.add(0, S // 2, "too soon")
    policy.add(0, 2 * S, "fine")
    assert policy.stats["lower_bound_violations"] == [1, 0]


def test_nine_inputs():
    policy = ApproximateTimePolicy(9, 3)
    for index in range(8):
        assert policy.add(index, 7, index) == []
    assert policy.add(8, 7, 8) == [tuple(range(9))]


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(num_inputs=1, queue_size=5),
        dict(num_inputs=10, queue_size=5),
        dict(num_inputs=2, queue_size=0),
        dict(num_inputs=2, queue_size=5, age_penalty=-0.1),
        dict(num_inputs=2, queue_size=5, age_penalty=float("nan")),
        dict(num_inputs=2, queue_size=5, max_interval_ns=-1),
        dict(num_inputs=2, queue_size=5, lower_bounds_ns=[0]),
        dict(num_inputs=2, queue_size=5, lower_bounds_ns=[0, -1]),
        dict(num_inputs=2, queue_size=5, out_of_order="ignore"),
    ],
)
def test_bad_configuration_raises_config_error(kwargs):
    with pytest.raises(ConfigError):
        ApproximateTimePolicy(**kwargs)


def test_bad_add_arguments_raise_typed_errors():
    policy = ApproximateTimePolicy(2, 5)
    with pytest.raises(ConfigError):
        policy.add(2, 0, "x")
    with pytest.raises(StampError):
        policy.add(0, 1.5, "x")
    with pytest.raises(StampError):
        policy.add(0, -1, "x")


streams = st.lists(st.tuples(st.integers(0, 2), st.integers(-3, 30)), max_size=60)


@settings(max_examples=150, deadline=None)
@given(events=streams, queue_size=st.integers(1, 4), max_interval=st.one_of(st.none(), st.integers(0, 8)))
def test_every_message_is_accounted_for_exactly_once(events, queue_size, max_interval):
    # Per input, stamps accumulate random gaps; a negative gap makes an out-of-order message.
    clock = [100, 100, 100]
    policy = ApproximateTimePolicy(3, queue_size, max_interval_ns=max_interval, lower_bounds_ns=[0, 0, 0])
    dropped, emitted = [], []
    policy.on_drop = lambda i, t, item, why: dropped.append(item)
    for serial, (index, gap) in enumerate(events):
        clock[index] += gap
        emitted += policy.add(index, clock[index], (index, clock[index], serial))
    used = [item for s in emitted for item in s]
    assert len(used) == len(set(used))
    assert not set(used) & set(dropped)
    assert len(used) + len(dropped) + sum(policy.stats["queued"]) == len(events)
    stats = policy.stats
    for index in range(3):
        used_here = sum(1 for item in used if item[0] == index)
        assert stats["received"][index] == (
            used_here + stats["dropped"][index] - stats["out_of_order"][index] + stats["queued"][index]
        )
    for s in emitted:
        assert [item[0] for item in s] == [0, 1, 2]
        if max_interval is not None:
            stamps = [item[1] for item in s]
            assert max(stamps) - min(stamps) <= max_interval
    for index in range(3):  # sets come out in time order on every input (so they never cross)
        serials = [s[index][2] for s in emitted]
        assert serials == sorted(serials)
        stamps = [s[index][1] for s in emitted]
        assert stamps == sorted(stamps)


def test_lidar_10hz_with_camera_30hz_pairs_each_scan_with_its_nearest_frame():
    # Realistic rates and latencies: each scan's nearest frame is unique and < half a frame period
    # away, so the minimal sets are exactly (scan, nearest frame); every other frame is superseded.
    ms = 1_000_000
    rng = np.random.default_rng(0)
    scans = [1000 * ms + k * 100 * ms + int(rng.integers(-3 * ms, 3 * ms)) for k in range(50)]
    frames = [800 * ms + 7 * ms + int(k * 33.333 * ms) for k in range(160)]
    arrivals = sorted([(t + 5 * ms, 0, t) for t in scans] + [(t + 15 * ms, 1, t) for t in frames])
    policy = ApproximateTimePolicy(2, 10)
    emitted = [s for _, index, stamp in arrivals for s in policy.add(index, stamp, stamp)]
    assert emitted == [(scan, min(frames, key=lambda f: abs(f - scan))) for scan in scans]
    assert policy.stats["dropped_by_reason"] == {"superseded": 104}


def test_age_penalty_truncates_to_whole_nanoseconds_as_rclcpp_duration_does():
    # a(0 s) A(6 s) b(11 s), age_penalty 0.2.  On b, the set (b, A) [start 6 s, end 11 s] replaces the candidate
    # (a, A) [0 s, 6 s] iff (11 - 6) s * 1.2 < 6 s - 0 s.  The double 1.2 is 1.19999999999999995559..., and C++
    # truncates the product to 5999999999 ns (< 6 s): (b, A) wins and is final (a is superseded).  An exactly
    # rounded 6e9 would keep (a, A) instead.
    policy = ApproximateTimePolicy(2, 10, age_penalty=0.2)
    S = 10**9
    assert policy.add(0, 0, "a") == [] and policy.add(1, 6 * S, "A") == []
    assert policy.add(0, 11 * S, "b") == [("b", "A")]
