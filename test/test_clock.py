"""The shared clock-jump rule (core.clock) and a forward jump through the offline graph's stages."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from weedseg_ros.core.clock import AHEAD, BACK, CLOCK_JUMP_AHEAD_NS, CLOCK_JUMP_NS, StreamClock, clock_jump
from weedseg_ros.core.odometry import PoseHistory
from weedseg_ros.core.transforms import planar_transform
from weedseg_ros.errors import InputRejected

S0 = 1_700_000_000 * 1_000_000_000
MS = 1_000_000


def test_a_stream_clock_tells_jumps_both_ways_from_disorder_and_pauses() -> None:
    assert clock_jump(None, S0) is None
    assert clock_jump(S0, S0 - CLOCK_JUMP_NS - 1) == BACK and clock_jump(S0, S0 - CLOCK_JUMP_NS) is None
    assert clock_jump(S0, S0 + CLOCK_JUMP_AHEAD_NS + 1) == AHEAD and clock_jump(S0, S0 + CLOCK_JUMP_AHEAD_NS) is None
    clock = StreamClock()
    assert [clock.observe(s) for s in (S0, S0 - 5 * MS, S0 + 30_000 * MS)] == [None, None, None]  # disorder, a pause
    assert clock.observe(10 * MS) == BACK and clock.newest_ns == 10 * MS  # the new timeline starts there
    assert clock.observe(S0) == AHEAD and clock.newest_ns == S0
    assert clock.observe(S0 + 100 * MS) is None


def test_admit_returns_a_jump_and_refuses_a_step_back_or_a_repeat_the_stream_does_not_allow() -> None:
    clock = StreamClock("scan")
    assert clock.admit(S0) is None and clock.newest_ns is None  # admitting records nothing
    clock.observe(S0)
    for stamp in (S0 - 5 * MS, S0):
        with pytest.raises(InputRejected, match="scan stamp") as refused:
            clock.admit(stamp)
        assert refused.value.reason == "out_of_order"
    assert clock.newest_ns == S0
    assert clock.admit(S0 - CLOCK_JUMP_NS - 1) == BACK and clock.admit(S0 + CLOCK_JUMP_AHEAD_NS + 1) == AHEAD
    batch = StreamClock("IMU", repeats=True)
    batch.observe(S0)
    assert batch.admit(S0) is None
    with pytest.raises(InputRejected):
        batch.admit(S0 - 1)


def test_odometry_confirms_a_jump_ahead_and_keeps_only_the_new_timeline() -> None:
    history = PoseHistory(max_age_ns=10_000 * MS, max_gap_ns=500 * MS)
    for k in range(20):
        history.add(10 * MS + k * 20 * MS, planar_transform(k * 0.02, 0.0, 0.0))
    first = history.add(S0, planar_transform(5.0, 0.0, 0.0))
    assert not first.clock_jumped_ahead and len(history) == 21  # a suspect: could be one glitched stamp
    second = history.add(S0 + 20 * MS, planar_transform(5.02, 0.0, 0.0))
    assert second.clock_jumped_ahead and list(history.stamps) == [S0, S0 + 20 * MS]


def test_keep_timeline_clears_an_old_history_and_keeps_a_restarted_one() -> None:
    history = PoseHistory(max_age_ns=10_000 * MS)
    for k in range(100):
        history.add(S0 + k * 20 * MS, np.eye(4))
    history.keep_timeline(S0 + 100 * MS)  # a jump back to it: the history's newest is 1.9 s after it
    assert len(history) == 0
    for k in range(100):
        history.add(10 * MS + k * 20 * MS, np.eye(4))
    history.keep_timeline(S0)  # a jump ahead: every sample is far before it
    assert len(history) == 0
    for k in range(10):
        history.add(S0 + k * 20 * MS, np.eye(4))
    history.keep_timeline(S0 + 50 * MS)  # the new timeline's odometry came first: kept
    assert len(history) == 10


@pytest.fixture(scope="module")
def drive_messages(tmp_path_factory) -> list:
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording

    bag = tmp_path_factory.mktemp("clock") / "drive"
    simulate_recording(sim_config("boxwood", "vlp16", seconds=2.0, seed=7, day=2), bag, progress=False)
    with BagReader(bag) as reader:
        topics = [t for t in ("/lidar/points", "/odom", "/camera/image_raw", "/camera/camera_info") if t in reader.topics]
        return bag, [(m.topic, reader.decode(m)) for m in reader.messages(topics)]


def _frames(bag: Path, stream: list, lo_ns: int) -> int:
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files

    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(bag)), extract_features=False)
    return sum(1 for topic, msg in stream for frame in graph.feed(topic, msg) if frame.stamp_ns >= lo_ns)


@pytest.mark.parametrize("topic", ["/lidar/points", "/odom", "/camera/image_raw", "/camera/camera_info"])
@pytest.mark.parametrize("shift_s", [-1_700_000_000, 300_000_000], ids=["past", "future"])
def test_one_input_of_another_clock_costs_the_valid_drive_after_it_at_most_one_frame(drive_messages, topic, shift_s):
    """Half the drive's messages of one input, stamped ~1.7e9 s earlier (the drive after them jumps ahead) or
    3e8 s later (it jumps back), then the whole drive: through the offline graph's stages, frames of the drive."""
    from weedseg_ros.msgs.time import ns_to_stamp, stamp_to_ns

    bag, messages = drive_messages
    lo = min(stamp_to_ns(msg.header.stamp) for _, msg in messages)
    garbage = []
    for name, msg in [m for m in messages if m[0] == topic][: len(messages) // 8]:
        msg = copy.deepcopy(msg)
        msg.header.stamp = ns_to_stamp(stamp_to_ns(msg.header.stamp) + shift_s * 1_000_000_000)
        garbage.append((name, msg))
    plain = _frames(bag, messages, lo)
    after = _frames(bag, garbage + messages, lo)
    assert plain >= 10 and plain - after <= 1, (plain, after)
