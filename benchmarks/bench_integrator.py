"""Benchmark of the scan integrator (core/integrator.py): per-scan time with a 10-scan buffer.

Levelled synthetic VLP-16 scans (~13k finite points of 28.8k, Velodyne 22-byte layout) are added while the
robot drives at 1 m/s (10 Hz), each followed by the integrated cloud in the crop window.  Baseline measured in
the same run: a naive integrator that keeps the raw scans and, per query, transforms every buffered scan into
odom and crops it with numpy (``cloud.concatenate`` of ``with_xyz`` copies), which is what the cache and the
per-scan bounding boxes save.  Prints median / 90th percentile wall and CPU times and ratios.
Target: <= 10 ms per scan (insert + integrated).

Per-point times: ``insert`` of a 30k-point scan whose points all have their own time (Velodyne-like, spread
over 0.1 s; odometry at 50 Hz), vectorised placement (points in time order, and shuffled as in a column-major
organized cloud) against the per-distinct-time reference (one 4x4 pose per distinct time,
``test_integrator.PerTimeIntegrator``) and against the same scan without the time field, interleaved in one
run.  Target: <= 3 ms per scan.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_integrator.py [--scans 60] [--inserts 60]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "test"))

from _timing import WallCpuTimer  # noqa: E402
from test_ground_scene import MOUNT, NOMINAL_HEIGHT, VELODYNE_DTYPE, vlp16_scan  # noqa: E402
from test_integrator import PerTimeIntegrator  # noqa: E402

from weedseg_ros.core import cloud as cloudlib  # noqa: E402
from weedseg_ros.core.config import replace  # noqa: E402
from weedseg_ros.core.ground import GroundConfig, PoseCorrector  # noqa: E402
from weedseg_ros.core.integrator import IntegratorConfig, ScanIntegrator  # noqa: E402
from weedseg_ros.core.odometry import PoseHistory  # noqa: E402
from weedseg_ros.core.transforms import invert_transform, planar_transform  # noqa: E402
from _record import recorded  # noqa: E402

SCAN_NS = 100_000_000


def _naive(buffer: list, cloud: np.ndarray, stamp: int, pose: np.ndarray, config: IntegratorConfig) -> np.ndarray:
    """Baseline: keep raw scans, transform and crop all of them on every query."""
    buffer.append((cloud.reshape(-1), stamp, pose))
    del buffer[: max(0, len(buffer) - config.max_scans)]
    to_fp = invert_transform(pose)
    parts = []
    for scan, scan_stamp, scan_pose in buffer:
        finite = scan[cloudlib.finite_mask(scan)]
        odom = cloudlib.transform_points(scan_pose, cloudlib.xyz(finite))
        local = cloudlib.transform_points(to_fp, odom)
        keep = ((local[:, 0] >= config.x_min) & (local[:, 0] <= config.x_max)
                & (local[:, 1] >= config.y_min) & (local[:, 1] <= config.y_max))
        placed = cloudlib.with_xyz(finite[keep], odom[keep])
        age = np.full(placed.size, (stamp - scan_stamp) * 1e-9, np.float32)
        parts.append(cloudlib.with_fields(placed, {"age": age}))
    return cloudlib.concatenate(parts)


def _time(label: str, run, scans: int, baseline: float | None = None) -> float:
    timer, sizes = WallCpuTimer(), []
    for i in range(scans):
        with timer:
            out = run(i)
        sizes.append(out.size)
    wall, cpu = timer.wall, timer.cpu
    skip = min(10, scans // 2)  # buffer filled
    med, p90, cpu_med = (float(np.median(wall[skip:]) * 1e3), float(np.percentile(wall[skip:], 90) * 1e3),
                         float(np.median(cpu[skip:]) * 1e3))
    ratio = f"  x{baseline / cpu_med:5.2f} faster than the naive baseline" if baseline else ""
    print(f"  {label:<44} wall {med:6.2f} ms (p90 {p90:6.2f})  cpu {cpu_med:6.2f} ms  "
          f"out {int(np.median(sizes[skip:])):>7} pts{ratio}")
    return cpu_med


def _timed_points_scan(n: int, seed: int = 0) -> np.ndarray:
    """Velodyne-layout scan of ``n`` ground/plant points, every one with its own ``time`` in [0, 0.1 s)."""
    rng = np.random.default_rng(seed)
    cloud = np.zeros(n, dtype=VELODYNE_DTYPE)
    azimuth, distance = rng.uniform(-np.pi, np.pi, n), rng.uniform(1.0, 20.0, n)
    cloud["x"], cloud["y"] = distance * np.cos(azimuth), distance * np.sin(azimuth)
    cloud["z"] = rng.uniform(-0.05, 0.6, n)
    cloud["intensity"] = rng.uniform(0.0, 100.0, n)
    cloud["ring"] = np.arange(n) % 16
    cloud["time"] = np.arange(n) * (0.1 / n)  # firing order: rising, all distinct
    return cloud


def bench_point_times(inserts: int, n: int = 30_000) -> None:
    """Median CPU ms of insert per scan: vectorised per-point poses (points in time order, and shuffled),
    the per-distinct-time reference, no time field."""
    cloud = _timed_points_scan(n)
    offsets = np.rint(cloud["time"].astype(np.float64) * 1e9).astype(np.int64)
    history = PoseHistory(10 ** 12)
    for k in range(5 * inserts + 10):  # 50 Hz, driving 1 m/s while turning 0.3 rad/s
        history.add(k * 20_000_000, planar_transform(0.02 * k, 0.004 * k, 0.006 * k))
    shuffled = np.random.default_rng(1).permutation(n)  # points out of time order (column-major organized)
    config = IntegratorConfig(max_scans=10)
    runs = {"vectorised per-point poses": (ScanIntegrator(config), slice(None)),
            "  points out of time order": (ScanIntegrator(config), shuffled),
            "per-distinct-time reference": (PerTimeIntegrator(config), slice(None)),
            "no time field": (ScanIntegrator(config), None)}
    timers = {label: WallCpuTimer() for label in runs}
    for i in range(inserts):  # interleaved: a load change hits all alike
        stamp = (i + 1) * SCAN_NS
        pose = history.at(stamp)
        for label, (integrator, order) in runs.items():
            scan, times = (cloud, None) if order is None else (cloud[order], stamp + offsets[order])
            with timers[label]:
                integrator.insert(scan, stamp, pose, point_times=times, history=None if order is None else history)
    skip = min(5, inserts // 2)
    cpu = {label: float(np.median(timer.cpu[skip:]) * 1e3) for label, timer in timers.items()}
    wall = {label: float(np.median(timer.wall[skip:]) * 1e3) for label, timer in timers.items()}
    print(f"\ninsert of a {n}-point scan, {np.unique(offsets).size} distinct point times over 0.1 s, "
          f"odometry 50 Hz ({inserts} scans, medians)")
    reference = cpu["per-distinct-time reference"]
    for label in runs:
        print(f"  {label:<30} cpu {cpu[label]:6.2f} ms  wall {wall[label]:6.2f} ms  "
              f"x{reference / cpu[label]:5.2f} vs the per-distinct-time reference")
    print(f"  per-point time cost over the no-time insert: {cpu['vectorised per-point poses'] - cpu['no time field']:.2f}"
          f" ms (reference {reference - cpu['no time field']:.2f} ms); target <= 3 ms per scan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=60)
    parser.add_argument("--inserts", type=int, default=60)
    args = parser.parse_args()
    corrector = PoseCorrector(GroundConfig(lidar_to_base=MOUNT, nominal_height=NOMINAL_HEIGHT))
    levelled = [corrector.process(vlp16_scan(0.01, -0.01, 0.3, seed=i), (i + 1) * SCAN_NS)[0] for i in range(8)]
    poses = [planar_transform(0.1 * i, 0.02 * i, 0.005 * i) for i in range(args.scans)]
    print(f"{args.scans} scans of {levelled[0].size} levelled points (itemsize {levelled[0].dtype.itemsize} B), "
          f"10-scan buffer, 10 Hz at 1 m/s")
    config = IntegratorConfig(max_scans=10, x_min=-3.0, x_max=8.0, y_min=-4.0, y_max=4.0)

    buffer: list = []
    naive = _time("naive: transform + crop every scan per query",
                  lambda i: _naive(buffer, levelled[i % 8], (i + 1) * SCAN_NS, poses[i], config), args.scans)
    for label, cfg in (("ScanIntegrator.add (insert + integrated)", config),
                       ("  + voxel 5 cm", replace(config, voxel_size=0.05)),
                       ("  + decay 0.5 s", replace(config, decay_time=0.5)),
                       ("  + only when moved 0.25 m", replace(config, min_move_distance=0.25))):
        integrator = ScanIntegrator(cfg)
        _time(label, lambda i, it=integrator: it.add(levelled[i % 8], (i + 1) * SCAN_NS, poses[i]), args.scans,
              naive)

    history = PoseHistory(10_000_000_000)
    for k in range(args.scans * 10 + 20):  # 100 Hz odometry
        history.add(k * SCAN_NS // 10, planar_transform(0.01 * k, 0.002 * k, 0.0005 * k))
    integrator = ScanIntegrator(config)

    def per_point(i: int) -> np.ndarray:
        stamp = (i + 1) * SCAN_NS
        cloud = levelled[i % 8]
        times = stamp + np.rint(cloud["time"].astype(np.float64) * 1e9).astype(np.int64)
        return integrator.add(cloud, stamp, history.at(stamp), point_times=times, history=history)

    _time("  per-point poses from a 100 Hz PoseHistory", per_point, args.scans, naive)
    bench_point_times(args.inserts)


if __name__ == "__main__":
    with recorded(__file__):
        main()
