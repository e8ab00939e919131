"""A long day in the field, as scripted checks over DDS: clock jumps, shutdown, fuzz, overload, soak.

``python -m weedseg_ros.tools.longday CHECK [--out DIR] [...]`` (``make soak`` runs them all at full size)
simulates a short drive and trains a small model once (kept in ``--out``), starts the graph as node processes
(the five of ``ros2 launch``, or ``weedseg_all``) and drives it through one ordeal, printing its figures and
exiting 1 if a goal is missed.  The tests (``test/test_longday.py``) run the same checks smaller.

Checks (each returns a dict of figures with ``ok``):

* ``clock-jump``: the drive, then a stream of the same messages stamped ~1.7e9 s earlier, then the drive
  again (a forward jump), then a stream stamped later (the drive after it is a backward jump): scans of each
  valid pass that come out of the graph, against the first pass.
* ``shutdown``: SIGINT / SIGTERM to ``weedseg_all`` and to each node process, repeatedly, under traffic:
  exit codes, tracebacks in stderr, seconds to exit.
* ``fuzz``: malformed messages of every input type published into the running graph (the VLP-16 drive's, then
  the line-scan drive's with an IMU and compressed images), then the valid drive:
  processes alive, every fuzz message each node received dropped with a reason (none processed, none an
  ``internal_error``), the valid drive's scans against a pass before the fuzz.
* ``overload``: the drive looped at 3x for a while: processes alive, resident memory against the value after
  the first loop, skipped inputs by reason, then seconds until the graph is back at full rate at 1x.
* ``soak``: the drive looped at 1x: memory slope per process [MiB/min], the stages' queue lengths (from
  ``/diagnostics``) first and last, diagnostics levels outside the loop points.
"""


from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from weedseg_ros.tools.longday.clock_jump import check_clock_jump
from weedseg_ros.tools.longday.drive import EVERY_MESSAGE, NODE_ENV, SCAN_TOPICS, Drive, node_processes, prepare_drive
from weedseg_ros.tools.longday.fuzz import check_fuzz, fuzz_messages
from weedseg_ros.tools.longday.inputs import INPUT_TOPICS, INPUTS, GraphInput
from weedseg_ros.tools.longday.load import check_overload, check_soak
from weedseg_ros.tools.longday.probe import Probe, replay, running_graph
from weedseg_ros.tools.longday.shutdown import check_shutdown

__all__ = ["Drive", "prepare_drive", "node_processes", "Probe", "running_graph", "replay", "check_clock_jump",
           "check_fuzz", "fuzz_messages", "check_overload", "check_soak", "check_shutdown", "CHECKS", "main",
           "EVERY_MESSAGE", "NODE_ENV", "SCAN_TOPICS", "INPUT_TOPICS", "INPUTS", "GraphInput"]


CHECKS: dict[str, Callable[..., dict[str, Any]]] = {"clock-jump": check_clock_jump, "shutdown": check_shutdown,
                                                   "fuzz": check_fuzz, "overload": check_overload, "soak": check_soak}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m weedseg_ros.tools.longday", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checks", nargs="+", choices=[*CHECKS, "all"])
    parser.add_argument("--out", type=Path, default=Path("longday_out"), help="drive, model and logs")
    parser.add_argument("--rounds", type=int, default=10, help="shutdown: stops of each kind of graph")
    parser.add_argument("--graphs", nargs="+", choices=("all", "five"), default=["all", "five"],
                        help="shutdown: weedseg_all and/or the five node processes")
    parser.add_argument("--signals", nargs="+", choices=("INT", "TERM"), default=["INT", "TERM"],
                        help="shutdown: the signals, in turn")
    parser.add_argument("--count", type=int, default=5000, help="fuzz: malformed messages")
    parser.add_argument("--overload-seconds", type=float, default=60.0, help="overload: seconds at 3x")
    parser.add_argument("--soak-seconds", type=float, default=600.0, help="soak: seconds at 1x")
    parser.add_argument("--drive-seconds", type=float, default=3.0,
                        help="length of the simulated drive of clock-jump, shutdown and fuzz")
    parser.add_argument("--loop-drive-seconds", type=float, default=20.0,
                        help="length of the drive that overload and soak loop: longer than the 6 s a loop point "
                             "excuses, so the soak's diagnostics are checked between the loop points")
    args = parser.parse_args(argv)
    names = list(CHECKS) if "all" in args.checks else args.checks
    drive = prepare_drive(args.out, args.drive_seconds)
    loop_drive = prepare_drive(args.out, args.loop_drive_seconds) if {"overload", "soak"} & set(names) else drive
    ok = True
    for name in names:
        kwargs = {"shutdown": {"rounds": args.rounds, "graphs": args.graphs, "signals": args.signals}, "fuzz": {"count": args.count},
                  "overload": {"seconds": args.overload_seconds}, "soak": {"seconds": args.soak_seconds}}.get(name, {})
        runs = [("", loop_drive if name in ("overload", "soak") else drive)]
        if name == "fuzz":  # the line-scan robot's inputs too: LaserScan, Imu, CompressedImage
            runs.append((" (line scan, imu, compressed)", prepare_drive(args.out, args.drive_seconds, sensor="linescan",
                                                                         imu=True, compression="jpeg")))
        for label, run_drive in runs:
            started = time.monotonic()
            figures = CHECKS[name](run_drive, out=args.out, **kwargs)
            figures["wall_s"] = round(time.monotonic() - started, 1)
            print(f"{name}{label}: {json.dumps(figures, default=float)}", flush=True)
            ok = ok and bool(figures["ok"])
    return 0 if ok else 1

