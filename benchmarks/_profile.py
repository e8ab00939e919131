"""Where a node process's CPU goes, from py-spy samples (``bench_graph.py --profile``; this is not a benchmark).

:func:`sampled` records every given process with py-spy (``record --nonblocking --format raw``: stacks of the
threads on CPU, 100 Hz) while its block runs; :func:`split` puts each sample in one category by the frames of
its stack, first match wins:

* ``stage``: the algorithm, a frame in ``weedseg_ros/core/``;
* ``conversion``: message <-> numpy (``weedseg_ros/msgs/``);
* ``publish``: rclpy's ``Publisher.publish`` (serialisation and the DDS write);
* ``take``: rclpy's ``_take_subscription`` (the DDS read and deserialisation);
* ``shell``: the node shells and diagnostics (another ``weedseg_ros`` frame);
* ``executor``: the rest of rclpy's executor (wait sets, scheduling);
* ``other``: anything else (interpreter, imports).

py-spy is a development tool, not a dependency: without it (on PATH or beside this Python) :func:`available` is
False.  It reads other processes' memory (ptrace): as root, or with ``kernel.yama.ptrace_scope`` 0.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Iterator, Mapping

__all__ = ["CATEGORIES", "available", "sampled", "split"]

CATEGORIES = ("stage", "conversion", "publish", "take", "shell", "executor", "other")
#: markers of a frame anywhere in the stack, in the order they are tried
_ANYWHERE = (("stage", "weedseg_ros/core/"), ("conversion", "weedseg_ros/msgs/"), ("publish", "Publisher.publish ("),
             ("take", "._take_subscription ("))
_EXECUTOR = "rclpy/executors.py"


def _category(frames: list[str]) -> str:
    """One sample's category; ``frames`` outermost first.  ``shell`` needs a ``weedseg_ros`` frame inside a
    callback (below the innermost executor frame): every stack starts in the node's own spin loop."""
    for name, marker in _ANYWHERE:
        if any(marker in frame for frame in frames):
            return name
    innermost = max((i for i, frame in enumerate(frames) if _EXECUTOR in frame), default=-1)
    if any("weedseg_ros/" in frame for frame in frames[innermost + 1:]):
        return "shell"
    return "executor" if innermost >= 0 else "other"


def _executable() -> str | None:
    """py-spy on PATH, else beside this Python (a virtual environment's bin/)."""
    beside = Path(sys.executable).parent / "py-spy"
    return shutil.which("py-spy") or (str(beside) if beside.is_file() else None)


def available() -> bool:
    return _executable() is not None


@contextlib.contextmanager
def sampled(pids: Mapping[str, int], out_dir: Path, rate_hz: int = 100) -> Iterator[dict[str, Path]]:
    """py-spy on every process of ``pids`` ({name: pid}) while the block runs; yields {name: raw stack file}."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {name: out_dir / f"{name}.txt" for name in pids}
    spies = [subprocess.Popen([_executable() or "py-spy", "record", "--pid", str(pid), "--rate", str(rate_hz),
                               "--nonblocking", "--format", "raw", "--output", str(files[name])],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for name, pid in pids.items()]
    try:
        yield files
    finally:
        for spy in spies:
            spy.send_signal(signal.SIGINT)  # py-spy writes its file on Ctrl-C
        for spy in spies:
            try:
                spy.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                spy.kill()


def split(raw_file: Path) -> dict[str, float]:
    """Share of the samples of one py-spy raw file per :data:`CATEGORIES` (empty if it holds none)."""
    counts: Counter[str] = Counter()
    if raw_file.is_file():
        for line in raw_file.read_text().splitlines():
            stack, _, number = line.rpartition(" ")
            if not stack or not number.isdigit():
                continue
            counts[_category(stack.split(";"))] += int(number)
    total = sum(counts.values())
    return {name: counts[name] / total for name in CATEGORIES} if total else {}
