"""The fuzz check: malformed messages of every input type published into the running graph, between two passes
of the drive."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from weedseg_ros.tools.longday.drive import EVERY_MESSAGE, Drive, node_names
from weedseg_ros.tools.longday.inputs import GRAPH_INPUT_OF, INPUT_TOPICS, INPUTS, refused_at_the_door
from weedseg_ros.tools.longday.probe import input_books, replay_pass, running_graph


def fuzz_messages(bag: Path, count: int, seed: int = 14) -> list[tuple[str, Any]]:
    """``count`` malformed messages for the graph's inputs, mutated (1-3 times) from the drive's own messages,
    each taken through the wire format and refused by the node that takes it (:func:`~weedseg_ros.tools.longday.inputs.refused_at_the_door`)."""
    import copy

    from rclpy.serialization import deserialize_message, serialize_message

    from weedseg_ros.bag.reader import BagReader

    rng = np.random.default_rng(seed)
    with BagReader(bag) as reader:
        held = [graph_input for graph_input in INPUTS if graph_input.topic in reader.topics]
        bases = {i.topic: [reader.decode(m) for m in reader.messages([i.topic])][:5] for i in held}
    mutations = {i.topic: i.mutations() for i in held}
    refused = {i.topic: refused_at_the_door(i) for i in held}
    topics = list(mutations)
    out: list[tuple[str, Any]] = []
    attempts = 0
    while len(out) < count:
        attempts += 1
        if attempts > 20 * count:
            raise RuntimeError(f"the mutator made only {len(out)} refused messages in {attempts} attempts")
        topic = topics[len(out) % len(topics)]
        msg = copy.deepcopy(bases[topic][int(rng.integers(0, len(bases[topic])))])
        for _ in range(int(rng.integers(1, 4))):
            mutations[topic][int(rng.integers(0, len(mutations[topic])))](msg, rng)
        try:
            wire = serialize_message(msg)
        except Exception:  # noqa: BLE001 - a value rclpy cannot send (out of its type's range): not a message
            continue
        msg = deserialize_message(wire, type(msg))
        if refused[topic](msg):
            out.append((topic, wire))
    return out


def check_fuzz(drive: Drive, count: int = 5000, rate: float = 0.5, out: Path | None = None,
               one_process: bool = False, per_second: float = 400.0) -> dict[str, Any]:
    """The drive (first pass); ``count`` malformed messages published into the running graph; the drive again.
    The nodes take every message (:data:`EVERY_MESSAGE`), so the passes differ by what the fuzz did only.
    Goals: no process exits, no ``internal_error``, every fuzz message a node received dropped with a reason
    and none processed, the drive after the fuzz classified within 2 scans of the first pass."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.bag.types import message_class

    garbage = fuzz_messages(drive.bag, count)
    lo, hi = drive.scan_stamps[0], drive.scan_stamps[-1]
    quiet = 4.0 / rate
    with running_graph(drive, one_process, parameters=EVERY_MESSAGE) as (nodes, probe):
        names = node_names(nodes)
        first = replay_pass(probe, drive.bag, rate, lo, hi, quiet)
        time.sleep(2.5)  # a diagnostics period after the pass
        before = input_books(probe, names)
        with BagReader(drive.bag) as reader:
            types = {t: message_class(reader.topics[t]) for t in INPUT_TOPICS if t in reader.topics}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        publishers = {t: probe.node.create_publisher(types[t], t, qos) for t in types}
        time.sleep(2.0)  # discovery
        started = time.monotonic()
        for k, (topic, wire) in enumerate(garbage):
            publishers[topic].publish(wire)
            delay = started + (k + 1) / per_second - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        fuzz_s = time.monotonic() - started
        time.sleep(4.0)  # the nodes work through their queues; then a diagnostics period
        after = input_books(probe, names)
        for publisher in publishers.values():
            probe.node.destroy_publisher(publisher)
        second = replay_pass(probe, drive.bag, rate, lo, hi, quiet)
        exited = nodes.exited()
        internal = {n: probe.value(n, "drops internal_error") for n in names}
        # what explains a lost scan: a clock jump (foreign traffic on the domain), a full queue, any drop
        explain = {n: {"clock_jumps": int(probe.value(n, "events clock_jump")),
                       **{f"drop {k}": int(v) for k, v in probe.prefixed(n, "drops ").items() if v > 0}}
                   for n in names}
    books = {}
    for name in GRAPH_INPUT_OF:
        delta = {k: after[name].get(k, 0.0) - before[name].get(k, 0.0) for k in after[name] if k != "received by input"}
        reasons = {k[5:]: int(v) for k, v in delta.items() if k.startswith("drop ") and v > 0 and k != "drop skipped_while_busy"}
        by_input = {t: int(n - before[name]["received by input"].get(t, 0.0))
                    for t, n in after[name]["received by input"].items()}
        books[name] = {"received": int(delta["received"]), "received_by_input": by_input,
                       "processed": int(delta["processed"]), "dropped": sum(reasons.values()), "reasons": reasons}
    lost = {t.rsplit("/", 1)[-1]: first[t] - second[t] for t in probe.outputs}
    figures = {"fuzz_messages": len(garbage), "fuzz_s": round(fuzz_s, 1), "per_node": books, "exited": exited,
               "internal_errors": internal, "first_pass": {t.rsplit("/", 1)[-1]: n for t, n in first.items()},
               "lost_after_fuzz": lost, "since_start": explain}
    figures["ok"] = (not exited and not any(internal.values()) and all(v <= 2 for v in lost.values())
                     and all(b["processed"] == 0 and b["dropped"] == b["received"] > 0 for b in books.values()))
    return figures

