"""The shutdown check: SIGINT / SIGTERM to ``weedseg_all`` and to each node process, repeatedly, under traffic."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from weedseg_ros.tools.longday.drive import Drive, node_processes
from weedseg_ros.tools.longday.probe import Probe, replay

_TRACEBACK = ("Traceback (most recent call last)", "RCLError", "Exception in thread")


def check_shutdown(drive: Drive, rounds: int = 10, rate: float = 0.5, out: Path | None = None, *,
                   graphs: Sequence[str] = ("all", "five"), signals: Sequence[str] = ("INT", "TERM"),
                   delay_s: tuple[float, float] = (1.0, 4.0)) -> dict[str, Any]:
    """``rounds`` stops of each of ``graphs`` (``all``: ``weedseg_all``; ``five``: the node processes), each after a
    random ``delay_s`` of replayed traffic, the signal cycling through ``signals`` (``INT``, ``TERM``) and
    shifted by one between the graphs: every process must exit 0 within 5 s with no traceback.  A failure's log
    tail is printed (with ``PYTHONFAULTHANDLER`` of :data:`NODE_ENV`, a crash's stacks of every thread)."""
    rng = np.random.default_rng(2024)
    failures: list[str] = []
    exit_s: list[float] = []
    stops = 0
    by_exit: dict[str, int] = {}
    probe = Probe(outputs=()).start()
    try:
        for round_ in range(rounds):
            for shift, kind in enumerate(graphs):
                sig = signal.Signals[f"SIG{signals[(round_ + shift) % len(signals)]}"]
                nodes = node_processes(drive, kind == "all", None if out is None else out / f"shutdown_{round_}")
                nodes.start()
                try:
                    nodes.wait_ready(probe.node, timeout_s=120.0)
                    stop = threading.Event()
                    traffic = threading.Thread(target=replay, args=(probe, drive.bag, rate),
                                               kwargs={"loop": True, "stop": stop}, daemon=True)
                    traffic.start()
                    time.sleep(float(rng.uniform(*delay_s)))
                    started = time.monotonic()
                    for process in nodes.processes.values():
                        process.send_signal(sig)
                    for name, process in nodes.processes.items():
                        try:
                            code = process.wait(timeout=5.0)
                        except subprocess.TimeoutExpired:
                            code = None
                        exit_s.append(time.monotonic() - started)
                        stops += 1
                        by_exit[f"{name} {sig.name}: {code}"] = by_exit.get(f"{name} {sig.name}: {code}", 0) + 1
                        log = nodes.log(name)
                        if code != 0 or any(marker in log for marker in _TRACEBACK):
                            tail = "\n".join(log.splitlines()[-60:])
                            failures.append(f"{name} on {sig.name}: exit {code}\n{tail}")
                    stop.set()
                    traffic.join(timeout=30.0)
                finally:
                    nodes.stop(timeout_s=5.0)
                    if nodes._tmp is not None:
                        nodes._tmp.cleanup()
    finally:
        probe.close()
    figures = {"stops": stops, "failures": len(failures), "exit_s_max": max(exit_s, default=float("nan")),
               "exit_s_median": float(np.median(exit_s)) if exit_s else float("nan"), "exit_codes": by_exit}
    for failure in failures:
        print(f"shutdown failure: {failure}", file=sys.stderr)
    figures["ok"] = not failures and figures["exit_s_max"] <= 5.0
    return figures

