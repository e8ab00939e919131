"""Benchmark of the simulator (weedseg_ros/sim).

1. Ray casting: the hierarchical exact caster against a baseline measured in the same run, a uniform
   half-cell-step marcher over the height band (the straightforward vectorised method), on one VLP-16 sweep
   (28 800 rays) and one 640x480 camera frame (307 200 rays).  Prints both times, the ratio and how often
   both find the same hit (within 1 cm).
2. Components (CPU seconds, so a busy shared machine disturbs them less): field generation, one VLP-16 sweep,
   one camera frame, the messages of one lidar + one camera frame.
3. The target figure: wall time of a whole 20 s recording (VLP-16 10 Hz + 640x480 camera 10 Hz + odometry
   50 Hz) against the 60 s budget, with the machine's load average (other jobs share the 2 cores).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_sim.py [--seconds 20] [--no-recording]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from weedseg_ros.sim.config import sim_config
from weedseg_ros.sim.field import generate_field
from weedseg_ros.sim.raycast import HeightmapRaycaster
from weedseg_ros.sim.recording import _MessageFactory, simulate_recording
from weedseg_ros.sim.simulator import Simulator

from _timing import best_cpu_s
from _record import recorded  # noqa: E402


def uniform_march(height: np.ndarray, x0: float, y0: float, cell: float, origins: np.ndarray,
                  directions: np.ndarray, chunk: int = 20000) -> np.ndarray:
    """Baseline: march every ray in half-cell horizontal steps through the height band, first sample below."""
    zmax, zmin = float(height.max()), float(height.min())
    ny, nx = height.shape
    out = np.full(len(origins), np.inf)
    for start in range(0, len(origins), chunk):
        o, d = origins[start:start + chunk], directions[start:start + chunk]
        down = d[:, 2] < -1e-7
        dz = np.where(down, d[:, 2], -1.0)
        t0 = np.maximum((o[:, 2] - zmax) / -dz, 0.0)
        t1 = (o[:, 2] - zmin) / -dz
        # Only inside the map's x-y extent (as the hierarchical caster).
        for axis, lo, size in ((0, x0, nx), (1, y0, ny)):
            with np.errstate(divide="ignore", invalid="ignore"):
                ta = (lo - o[:, axis]) / d[:, axis]
                tb = (lo + size * cell - o[:, axis]) / d[:, axis]
            far = np.where(np.abs(d[:, axis]) < 1e-12, np.inf, np.maximum(ta, tb))
            near = np.where(np.abs(d[:, axis]) < 1e-12, -np.inf, np.minimum(ta, tb))
            t1 = np.minimum(t1, far)
            t0 = np.maximum(t0, near)
        down &= t1 > t0
        horizontal = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
        step = np.minimum(0.5 * cell / horizontal, (t1 - t0) / 2 + 1e-9)
        steps = int(np.ceil(np.max(np.where(down, (t1 - t0) / step, 0)))) + 1
        best = np.full(len(o), np.inf)
        for k in range(0, steps, 64):
            ts = t0[:, None] + step[:, None] * np.arange(k, min(k + 64, steps))[None, :]
            p = o[:, None, :] + d[:, None, :] * ts[..., None]
            ix = np.floor((p[..., 0] - x0) / cell).astype(np.intp)
            iy = np.floor((p[..., 1] - y0) / cell).astype(np.intp)
            inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (ts <= t1[:, None])
            h = height[np.clip(iy, 0, ny - 1), np.clip(ix, 0, nx - 1)]
            below = inside & (p[..., 2] <= h) & down[:, None]
            first = np.where(below.any(axis=1), ts[np.arange(len(o)), np.argmax(below, axis=1)], np.inf)
            best = np.minimum(best, first)
            if np.all(np.isfinite(best) | ~down):
                break
        out[start:start + chunk] = best
    return out


def bench_raycast(sim: Simulator) -> None:
    field = sim.field
    caster = HeightmapRaycaster(field.height, field.x0, field.y0, field.cell)
    lidar = sim.lidar
    t = 4.0
    poses = sim.true_poses(t + np.arange(lidar.firings) * lidar.firing_period) @ lidar.T_base_lidar
    lidar_dirs = np.einsum("fij,flj->fli", poses[:, :3, :3], lidar.directions).reshape(-1, 3)
    lidar_orig = np.repeat(poses[:, :3, 3], 16, axis=0)
    cam_T = sim.camera_pose(t)
    cam_dirs = sim.renderer.rays @ cam_T[:3, :3].T
    cam_orig = np.broadcast_to(cam_T[:3, 3], cam_dirs.shape)
    print("1. ray casting (CPU s; baseline = uniform half-cell marching on every k-th ray, scaled to all)",
          flush=True)
    for name, o, d, k in (("VLP-16 sweep", lidar_orig, lidar_dirs, 8), ("camera frame", cam_orig, cam_dirs, 64)):
        fast = best_cpu_s(lambda: caster.cast(o, d))
        steps = caster.last_steps / len(o)
        sub_o, sub_d = np.ascontiguousarray(o[::k]), np.ascontiguousarray(d[::k])
        start = time.process_time()
        ref = uniform_march(field.height, field.x0, field.y0, field.cell, sub_o, sub_d)
        slow = (time.process_time() - start) * len(o) / len(sub_o)
        hits = caster.cast(sub_o, sub_d)
        both = hits.in_map & np.isfinite(ref)
        same = np.mean(np.abs(hits.t[both] - ref[both]) < 0.01)
        print(f"   {name:<13} {len(o):>7} rays  hierarchical {fast:7.3f} s  uniform {slow:7.3f} s  "
              f"ratio {slow / fast:5.1f}x  same hit {100 * same:5.1f} %  ({steps:.1f} grid steps per ray)", flush=True)


def bench_components(sim: Simulator) -> None:
    print("2. components (CPU s, best of 3)", flush=True)
    config = sim.config
    print(f"   field generation ({sim.field.shape[1]}x{sim.field.shape[0]} cells)   "
          f"{best_cpu_s(lambda: generate_field(config.field), repeats=1):7.3f}", flush=True)
    print(f"   VLP-16 sweep (1800 firings x 16)       {best_cpu_s(lambda: sim.lidar_frame(40)):7.3f}")
    print(f"   camera frame {config.camera.width}x{config.camera.height} (render+shade)   "
          f"{best_cpu_s(lambda: sim.camera_frame(40)):7.3f}")
    factory = _MessageFactory(sim)
    lidar, camera = sim.lidar_frame(40), sim.camera_frame(40)

    def messages() -> None:
        factory.cloud(lidar.cloud, "velodyne", lidar.stamp_ns)
        factory.camera_messages(camera.stamp_ns, camera.image.rgb, camera.image.label)

    print(f"   messages of one sweep + one frame       {best_cpu_s(messages):7.4f}", flush=True)


def bench_recording(seconds: float) -> None:
    config = sim_config("boxwood", "vlp16", seconds=seconds, seed=1, day=1)
    out = Path(tempfile.mkdtemp(prefix="bench_sim_")) / "rec"
    load = os.getloadavg()[0]
    start = time.perf_counter()
    cpu_start = time.process_time()
    children_start = resource.getrusage(resource.RUSAGE_CHILDREN)
    summary = simulate_recording(config, out, progress=False)
    wall = time.perf_counter() - start
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    worker_cpu = (children.ru_utime - children_start.ru_utime) + (children.ru_stime - children_start.ru_stime)
    size = sum(f.stat().st_size for f in out.iterdir()) / 1e6
    print(f"3. recording {seconds:g} s (VLP-16 10 Hz + {config.camera.width}x{config.camera.height} camera "
          f"10 Hz + odometry 50 Hz): wall {wall:.1f} s (target <= {3 * seconds:.0f} s: "
          f"{'met' if wall <= 3 * seconds else 'NOT met'}), {size:.0f} MB, {sum(summary.message_counts.values())} messages")
    main_cpu = time.process_time() - cpu_start
    cores = os.cpu_count() or 1
    print(f"   CPU: main process {main_cpu:.1f} s + camera workers {worker_cpu:.1f} s; load average before {load:.1f} "
          f"on {cores} cores -> on an otherwise idle machine about {max(main_cpu, (main_cpu + worker_cpu) / cores):.0f} s wall")
    shutil.rmtree(out.parent, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--no-recording", action="store_true")
    args = parser.parse_args()
    sim = Simulator(sim_config("boxwood", "vlp16", seconds=20.0, seed=1, day=1))
    bench_raycast(sim)
    bench_components(sim)
    if not args.no_recording:
        bench_recording(args.seconds)


if __name__ == "__main__":
    with recorded(__file__):
        main()
