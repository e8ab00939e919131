"""Timing helpers shared by the benchmark scripts (``make bench`` runs ``benchmarks/bench_*.py``; this is not one).

The machine may be shared, so the scripts report medians (a load spike moves them little), minima (the least
disturbed run) or process CPU time (not charged for other jobs), and compare against a baseline measured in
the same run.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

__all__ = ["median_ms", "interleaved_median_ms", "interleaved_wall_cpu_ms", "best_wall_s", "best_cpu_s", "WallCpuTimer"]


def interleaved_median_ms(functions: dict[str, Callable[[], object]], repeat: int) -> dict[str, float]:
    """Median wall ms per function (one warm-up call each), in interleaved rounds so load changes hit all alike."""
    for function in functions.values():
        function()  # warm-up
    times: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(repeat):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            times[name].append(time.perf_counter() - start)
    return {name: 1e3 * float(np.median(values)) for name, values in times.items()}


def interleaved_wall_cpu_ms(
    functions: dict[object, Callable[[], object]], repeat: int
) -> dict[object, tuple[float, float]]:
    """(median wall ms, least process-CPU ms) per function, in interleaved rounds after one warm-up call each.

    On a loaded machine the wall time mostly measures the others' jobs; the least CPU time of the runs is the
    work itself (all threads: a multi-threaded OpenCV call is charged for every core it uses).
    """
    for function in functions.values():
        function()  # warm-up
    wall: dict[object, list[float]] = {name: [] for name in functions}
    cpu: dict[object, list[float]] = {name: [] for name in functions}
    for _ in range(repeat):
        for name, function in functions.items():
            with WallCpuTimer() as timer:
                function()
            wall[name] += timer.wall
            cpu[name] += timer.cpu
    return {name: (1e3 * float(np.median(wall[name])), 1e3 * min(cpu[name])) for name in functions}


def median_ms(func: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``func`` in milliseconds (one warm-up call first)."""
    return interleaved_median_ms({"func": func}, repeat)["func"]


def _best_s(fn: Callable[[], object], repeats: int, clock: Callable[[], float]) -> float:
    best = np.inf
    for _ in range(repeats):
        start = clock()
        fn()
        best = min(best, clock() - start)
    return best


def best_wall_s(fn: Callable[[], object], repeats: int = 3) -> float:
    """Best wall time of ``repeats`` runs in seconds (the minimum is the least disturbed)."""
    return _best_s(fn, repeats, time.perf_counter)


def best_cpu_s(fn: Callable[[], object], repeats: int = 3) -> float:
    """Best process CPU time of ``repeats`` runs in seconds (all threads: a multi-threaded BLAS is charged for
    every core it uses)."""
    return _best_s(fn, repeats, time.process_time)


class WallCpuTimer:
    """Wall and process-CPU seconds of each ``with`` block, appended to ``wall`` and ``cpu``."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def __enter__(self) -> "WallCpuTimer":
        self._wall, self._cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *_: object) -> None:
        self.wall.append(time.perf_counter() - self._wall)
        self.cpu.append(time.process_time() - self._cpu)
