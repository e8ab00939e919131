"""Benchmark of the scan integrator (core/integrator.py): per-scan time with a 10-scan buffer.

Levelled synthetic VLP-16 scans (~13k finite points of 28.8k, Velodyne 22-byte layout) are added while the
robot drives at 1 m/s (10 Hz), each followed by the integrated cloud in the crop window.  Baseline measured in
the same run: a naive integrator that keeps the raw scans and, per query, transforms every buffered scan into
odom and crops it with numpy (``cloud.concatenate`` of ``with_xyz`` copies), which is what the cache and the
per-scan bounding boxes save.  Prints median / 90th percentile wall and CPU times and ratios.
Target: <= 10 ms per scan (insert + integrated).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_integrator.py [--scans 60]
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
from test_ground_scene import MOUNT, NOMINAL_HEIGHT, vlp16_scan  # noqa: E402

from weedseg_ros.core import cloud as cloudlib  # noqa: E402
from weedseg_ros.core.config import replace  # noqa: E402
from weedseg_ros.core.ground import GroundConfig, PoseCorrector  # noqa: E402
from weedseg_ros.core.integrator import IntegratorConfig, ScanIntegrator  # noqa: E402
from weedseg_ros.core.odometry import PoseHistory  # noqa: E402
from weedseg_ros.core.transforms import invert_transform, planar_transform  # noqa: E402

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=60)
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


if __name__ == "__main__":
    main()
