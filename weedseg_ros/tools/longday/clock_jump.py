"""The clock-jump check: the drive, garbage stamped ~1.7e9 s earlier, the drive (a jump ahead), a stream
stamped later, the drive (a jump back)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

from weedseg_ros.tools.longday.drive import EVERY_MESSAGE, Drive, node_names
from weedseg_ros.tools.longday.inputs import INPUT_TOPICS
from weedseg_ros.tools.longday.probe import replay_pass, running_graph

#: The drive restamped this far back: stamps near zero after the drive's ~1.7e9 s (garbage of another clock).
PAST_SHIFT_NS = -1_700_000_000 * 1_000_000_000
#: ... and this far ahead (builtin_interfaces/Time holds int32 seconds: up to 2038).
FUTURE_SHIFT_NS = 300_000_000 * 1_000_000_000


def shifted_copy(source: Path, target: Path, shift_ns: int, topics: Sequence[str] = INPUT_TOPICS) -> Path:
    """``source``'s ``topics`` rewritten to ``target`` with every header stamp (and log time) moved by ``shift_ns``."""
    from rclpy.serialization import deserialize_message, serialize_message

    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.bag.types import message_class
    from weedseg_ros.bag.writer import BagWriter
    from weedseg_ros.msgs.time import ns_to_stamp, stamp_to_ns

    if (target / "metadata.yaml").exists():
        return target
    with BagReader(source) as reader, BagWriter(target) as writer:
        names = [t for t in topics if t in reader.topics]
        for name in names:
            writer.add_topic(name, reader.topics[name], list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages(names):
            cls = message_class(reader.topics[message.topic])
            msg = deserialize_message(message.raw, cls)
            msg.header.stamp = ns_to_stamp(stamp_to_ns(msg.header.stamp) + shift_ns)
            writer.write_raw(message.topic, message.stamp_ns + shift_ns, serialize_message(msg))
    return target


def check_clock_jump(drive: Drive, rate: float = 0.5, out: Path | None = None, one_process: bool = False) -> dict[str, Any]:
    """Over DDS: the drive; the drive restamped ~1.7e9 s earlier (garbage of another clock); the drive (a jump
    ahead of 1.7e9 s); the drive restamped 3e8 s later; the drive (a jump back).  Scans of the drive that
    come out integrated and classified in each valid pass; lost = first pass - pass; goal <= 2."""
    work = out or Path(drive.bag).parent
    past = shifted_copy(drive.bag, work / "drive_past", PAST_SHIFT_NS)
    future = shifted_copy(drive.bag, work / "drive_future", FUTURE_SHIFT_NS)
    lo, hi = drive.scan_stamps[0], drive.scan_stamps[-1]
    quiet = 4.0 / rate
    with running_graph(drive, one_process, parameters=EVERY_MESSAGE) as (nodes, probe):
        first = replay_pass(probe, drive.bag, rate, lo, hi, quiet)
        replay_pass(probe, past, rate, lo, hi, quiet)
        ahead = replay_pass(probe, drive.bag, rate, lo, hi, quiet)
        replay_pass(probe, future, rate, lo, hi, quiet)
        back = replay_pass(probe, drive.bag, rate, lo, hi, quiet)
        time.sleep(1.5)
        events = {name: probe.value(name, "events clock_jump") for name in node_names(nodes)}
        alive = not nodes.exited()
    figures: dict[str, Any] = {"scans": len(drive.scan_stamps)}
    for topic in probe.outputs:
        key = topic.rsplit("/", 1)[-1]
        figures[f"{key}_first"] = first[topic]
        figures[f"{key}_lost_after_jump_ahead"] = first[topic] - ahead[topic]
        figures[f"{key}_lost_after_jump_back"] = first[topic] - back[topic]
    figures["clock_jump_events"] = events
    figures["ok"] = alive and all(v <= 2 for k, v in figures.items() if k.endswith(("_ahead", "_back")))
    return figures

