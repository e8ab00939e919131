"""The overload and soak checks: the drive looped into the running graph, at 3x and at 1x."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from weedseg_ros.graph import absolute
from weedseg_ros.tools.graph import NodeProcesses
from weedseg_ros.tools.longday.drive import Drive, node_names
from weedseg_ros.tools.longday.inputs import NODE_OUTPUTS
from weedseg_ros.tools.longday.probe import Probe, input_books, replay, running_graph


class _Looping:
    """A looped replay in a thread, with the wall time each scan stamp was last published and the loop starts."""

    def __init__(self, probe: Probe, drive: Drive, rate: float) -> None:
        self.published: dict[int, float] = {}
        self.loop_starts: list[float] = []
        self.scans = 0
        self._last: int | None = None
        self._stop = threading.Event()
        self._scan_topic = drive.scan_topic
        self._stamps = _scan_stamp_of_log_time(drive)
        self._thread = threading.Thread(target=replay, args=(probe, drive.bag, rate),
                                        kwargs={"loop": True, "stop": self._stop, "on_publish": self._on_publish},
                                        daemon=True)

    def _on_publish(self, message: Any) -> None:
        if message.topic != self._scan_topic:
            return
        stamp = self._stamps[message.stamp_ns]
        now = time.monotonic()
        if self._last is None or stamp < self._last:
            self.loop_starts.append(now)
        self._last = stamp
        self.published[stamp] = now
        self.scans += 1

    def __enter__(self) -> _Looping:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=60.0)


def _scan_stamp_of_log_time(drive: Drive) -> dict[int, int]:
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns

    with BagReader(drive.bag) as reader:
        return {m.stamp_ns: stamp_to_ns(reader.decode(m).header.stamp) for m in reader.messages([drive.scan_topic])}


def _rss(nodes: NodeProcesses) -> dict[str, float]:
    from weedseg_ros.tools.demo import process_usage

    return {name: process_usage(process.pid)[1] for name, process in nodes.processes.items()}


def _latencies(probe: Probe, looping: _Looping, since: float, topic: str = absolute("classified")) -> list[tuple[float, float]]:
    """``(arrival, latency)`` of the outputs that arrived after ``since`` (latency from the scan's newest publication)."""
    with probe.lock:
        arrivals = [(a, s) for s, a in probe.stamps[topic] if a >= since]
    return [(a, a - looping.published[s]) for a, s in arrivals if s in looping.published and looping.published[s] <= a]


def _edge_books(probe: Probe, names: Sequence[str]) -> dict[str, dict[str, float]]:
    """Per node: messages of the other weedseg nodes published to it, received, and skipped while busy."""
    published: dict[str, float] = {}
    for name in names:
        for topic, n in probe.prefixed(name, "published since start ").items():
            published[topic] = published.get(topic, 0.0) + n
    books = {}
    for name in names:
        received = {t: n for t, n in probe.prefixed(name, "received since start ").items() if t in NODE_OUTPUTS}
        skipped = probe.prefixed(name, "skipped since start ")
        books[name] = {"published_to": sum(published.get(t, 0.0) for t in received), "received": sum(received.values()),
                       "skipped_while_busy": sum(skipped.get(t, 0.0) for t in received)}
    return books


def check_overload(drive: Drive, seconds: float = 60.0, rate: float = 3.0, out: Path | None = None,
                   one_process: bool = False, recovery_window_s: float = 15.0) -> dict[str, Any]:
    """The drive at 1x (the baseline latency), then looped at ``rate`` for ``seconds``, then at 1x again.
    Goals: no process exits; each process's RSS within 20 % of its value after the first overload loop; the
    messages between the nodes all received or counted as skipped; the graph back at its 1x latency within 2 s
    of the overload's end (recovery: from the switch to the first classified output from which on every
    output from which on 90 % of the outputs have a latency within 1.5x the baseline's 90th percentile + 0.2 s,
    as the baseline itself has by construction)."""
    with running_graph(drive, one_process, None if out is None else out / "overload_logs") as (nodes, probe):
        names = node_names(nodes)
        started = time.monotonic()
        with _Looping(probe, drive, 1.0) as baseline:
            while len(baseline.loop_starts) < 2 and time.monotonic() - started < 120:
                time.sleep(0.1)
        time.sleep(2.0)
        base = [lat for _, lat in _latencies(probe, baseline, started)]
        bound = 1.5 * float(np.percentile(base, 90)) + 0.2 if base else float("nan")
        rss_samples: list[tuple[float, dict[str, float]]] = []
        rss_after_first: dict[str, float] | None = None
        before = input_books(probe, names)
        edges_before = _edge_books(probe, names)
        overload_start = time.monotonic()
        with _Looping(probe, drive, rate) as loading:
            while time.monotonic() - overload_start < seconds and not nodes.exited():
                time.sleep(1.0)
                rss = _rss(nodes)
                rss_samples.append((time.monotonic() - overload_start, rss))
                if rss_after_first is None and len(loading.loop_starts) >= 2:
                    rss_after_first = rss
            loops = len(loading.loop_starts)
            scans_loaded = loading.scans
        switch = time.monotonic()
        with _Looping(probe, drive, 1.0) as recovery:
            time.sleep(recovery_window_s)
        time.sleep(2.0)
        after = input_books(probe, names)
        edges = _edge_books(probe, names)
        exited = nodes.exited()
        lat = _latencies(probe, recovery, switch)
        recovered_at = None
        for k, (arrival, latency) in enumerate(lat):
            rest = [l2 <= bound for _, l2 in lat[k:]]
            if latency <= bound and sum(rest) >= 0.9 * len(rest):
                recovered_at = arrival - switch
                break
        tail = [a for a, _ in lat if recovered_at is not None and a - switch >= recovered_at]
        rate_after = (len(tail) - 1) / (tail[-1] - tail[0]) if len(tail) > 2 else 0.0
    last_rss = rss_samples[-1][1] if rss_samples else {}
    first_rss = rss_after_first or (rss_samples[0][1] if rss_samples else {})
    growth = {n: round(100.0 * (last_rss[n] - first_rss[n]) / first_rss[n], 1) for n in last_rss if first_rss.get(n)}
    skipped = {n: {k[5:]: int(after[n].get(k, 0) - before[n].get(k, 0)) for k in after[n]
                   if k.startswith("drop ") and after[n].get(k, 0) > before[n].get(k, 0)} for n in names}
    # counted from the end of the baseline: what discovery lost while the processes were starting is not overload
    uncounted = {n: int(sum(sign * (b[k] - edges_before[n][k]) for k, sign in
                            (("published_to", 1), ("received", -1), ("skipped_while_busy", -1))))
                 for n, b in edges.items() if b["published_to"] - edges_before[n]["published_to"]}
    scan_period = float(np.median(np.diff(drive.scan_stamps))) / 1e9
    figures = {"overload_s": round(time.monotonic() - overload_start - recovery_window_s - 2.0, 1), "rate": rate,
               "loops": loops, "scans_published": scans_loaded, "exited": exited,
               "rss_mib_after_first_loop": {n: round(v, 1) for n, v in first_rss.items()},
               "rss_mib_end": {n: round(v, 1) for n, v in last_rss.items()}, "rss_growth_percent": growth,
               "drops_during_overload": skipped, "uncounted_between_nodes": uncounted,
               "baseline_latency_p90_s": round(float(np.percentile(base, 90)), 3) if base else None,
               "latency_bound_s": round(bound, 3), "recovery_s": None if recovered_at is None else round(recovered_at, 2),
               "classified_hz_after_recovery": round(rate_after, 2), "scan_hz": round(1.0 / scan_period, 2)}
    figures["ok"] = (not exited and all(abs(g) <= 20.0 for g in growth.values()) and recovered_at is not None
                     and recovered_at <= 2.0 and all(abs(u) <= 2 for u in uncounted.values()))
    return figures


def _slope_mib_per_min(samples: list[tuple[float, float]]) -> float:
    t = np.array([s for s, _ in samples]) / 60.0
    v = np.array([m for _, m in samples])
    return float(np.polyfit(t, v, 1)[0]) if t.size >= 3 else float("nan")


def check_soak(drive: Drive, seconds: float = 600.0, rate: float = 1.0, out: Path | None = None,
               one_process: bool = False, sample_s: float = 5.0) -> dict[str, Any]:
    """The drive looped at ``rate`` for ``seconds``: memory slope per process [MiB/min] after the first loop,
    every ``queue *`` the nodes report (largest value in the first and in the last third), and the diagnostics
    that were not OK outside the loop points (1 s before to 5 s after a loop starts)."""
    with running_graph(drive, one_process, None if out is None else out / "soak_logs") as (nodes, probe):
        names = node_names(nodes)
        rss: dict[str, list[tuple[float, float]]] = {}
        queues: dict[str, list[tuple[float, float]]] = {}
        start = time.monotonic()
        with _Looping(probe, drive, rate) as looping:
            while time.monotonic() - start < seconds and not nodes.exited():
                time.sleep(sample_s)
                now = time.monotonic() - start
                if len(looping.loop_starts) >= 2:
                    for name, value in _rss(nodes).items():
                        rss.setdefault(name, []).append((now, value))
                for name in names:
                    for queue, value in probe.prefixed(name, "queue ").items():
                        queues.setdefault(f"{name}.{queue}", []).append((now, value))
            loop_starts = list(looping.loop_starts)
            scans = looping.scans
        exited = nodes.exited()
        with probe.lock:
            levels = [entry for entry in probe.levels if start <= entry[0]]
    outside = [(round(t - start, 1), n, lvl, msg) for t, n, lvl, msg in levels
               if lvl != 0 and not any(-1.0 <= t - loop <= 5.0 for loop in loop_starts)]
    third = seconds / 3.0
    queue_growth = {}
    for name, samples in queues.items():
        early = [v for t, v in samples if t <= third]
        late = [v for t, v in samples if t >= 2 * third]
        if early and late:
            queue_growth[name] = (max(early), max(late))
    growing = {n: v for n, v in queue_growth.items() if v[1] > max(1.2 * v[0], v[0] + 2)}
    slopes = {n: round(_slope_mib_per_min(v), 3) for n, v in rss.items()}
    figures = {"soak_s": round(time.monotonic() - start, 1), "rate": rate, "loops": len(loop_starts), "scans": scans,
               "exited": exited, "rss_mib_first": {n: round(v[0][1], 1) for n, v in rss.items() if v},
               "rss_mib_last": {n: round(v[-1][1], 1) for n, v in rss.items() if v}, "rss_slope_mib_per_min": slopes,
               "queues_max_first_last_third": queue_growth, "queues_growing": growing,
               "statuses": len(levels), "not_ok_total": sum(1 for entry in levels if entry[2] != 0),
               "loop_windows_cover_percent": round(min(100.0, 100.0 * 6.0 * len(loop_starts) / max(seconds, 1e-9)), 1),
               "not_ok_outside_loop_points": len(outside), "not_ok_examples": outside[:5]}
    figures["ok"] = not exited and not growing and not outside and all(abs(v) < 1.0 for v in slopes.values())
    return figures


