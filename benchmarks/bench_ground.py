"""Benchmark of the pose corrector (core/ground.py): per-scan time and roll/pitch/z error.

Scenes: synthetic VLP-16-like organized scans (1800 x 16 = 28.8k points, NaN for no return, 1 cm range noise,
rows of boxwood spheres) ray-cast for base_link at a known random roll/pitch/height (test/test_ground_scene.py),
and line scans of the same kind.  Baselines measured in the same run on the same scans: no correction (the
nominal mounting) and Patchwork++ (pypatchworkpp ground segmentation followed by a least-squares plane on its
ground points within the same fit range).  Prints per-scan times (median / 90th percentile), RMS errors and
ratios.  Targets: <= 10 ms per scan, roll/pitch RMS <= 0.3 deg, z RMS <= 1 cm.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_ground.py [--scans 40] [--sim-seconds 10]

With weedseg_ros.sim present it also runs on simulated drives (VLP-16 and line scan) against the true pose.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

# One BLAS thread: a per-scan pipeline shares the robot's cores, and idle OpenBLAS workers spin (and would be
# counted in the process CPU time printed below).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "test"))

from _timing import WallCpuTimer  # noqa: E402
from test_ground_scene import LINE_MOUNT, MOUNT, NOMINAL_HEIGHT, line_scan, vlp16_scan  # noqa: E402

from weedseg_ros.core.config import replace  # noqa: E402
from weedseg_ros.core.ground import GroundConfig, PoseCorrector  # noqa: E402
from weedseg_ros.core.ground_fit import roll_pitch_from_normal  # noqa: E402
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy  # noqa: E402
from _record import recorded  # noqa: E402

DEG = 180.0 / math.pi


def _poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    roll = np.clip(rng.normal(0.0, 3.0 / DEG, n), -0.15, 0.15)
    pitch = np.clip(rng.normal(0.0, 3.0 / DEG, n), -0.15, 0.15)
    z = NOMINAL_HEIGHT + np.clip(rng.normal(0.0, 0.03, n), -0.1, 0.1)
    return np.stack([roll, pitch, z], 1)


def _rms(errors: np.ndarray) -> tuple[float, float, float]:
    e = np.sqrt(np.mean(np.asarray(errors) ** 2, axis=0))
    return float(e[0] * DEG), float(e[1] * DEG), float(e[2] * 100.0)


def _report(name: str, timer: WallCpuTimer | None, errors: np.ndarray, baseline_ms: float | None = None) -> float:
    roll, pitch, z = _rms(errors)
    if timer is None:
        print(f"  {name:<26} {'':41} RMS roll {roll:6.3f} deg  pitch {pitch:6.3f} deg  z {z:6.2f} cm")
        return 0.0
    median = float(np.median(timer.wall) * 1e3)
    cpu = float(np.median(timer.cpu) * 1e3)
    p90 = float(np.percentile(timer.wall, 90) * 1e3)
    ratio = f"  cpu time x{cpu / baseline_ms:5.2f} of ours" if baseline_ms else ""
    print(f"  {name:<26} wall {median:6.2f} ms (p90 {p90:6.2f}) cpu {cpu:6.2f} ms  RMS roll {roll:6.3f} deg"
          f"  pitch {pitch:6.3f} deg  z {z:6.2f} cm{ratio}")
    return cpu


def _patchwork(clouds: list[np.ndarray], poses: np.ndarray, max_range: float, *, mount: tuple = MOUNT,
               nominal_height: float = NOMINAL_HEIGHT) -> tuple[WallCpuTimer, np.ndarray] | None:
    try:
        import pypatchworkpp
    except ImportError:
        print("  pypatchworkpp not installed: baseline skipped")
        return None
    T = extrinsic_from_xyzrpy(mount)
    params = pypatchworkpp.Parameters()
    params.sensor_height = float(T[2, 3] + nominal_height)
    params.verbose = False
    params.min_range = 0.5
    params.max_range = 40.0
    estimator = pypatchworkpp.patchworkpp(params)
    timer, errors = WallCpuTimer(), []
    for cloud, (roll, pitch, z) in zip(clouds, poses):
        timer.__enter__()
        flat = cloud.reshape(-1)
        finite = np.isfinite(flat["x"]) & np.isfinite(flat["y"]) & np.isfinite(flat["z"])
        points = np.stack([flat[n][finite] for n in "xyz"], 1).astype(np.float64)
        # Patchwork++ expects a sensor-centred frame with z up: the nominal base_link axes at the lidar.
        levelled = points @ T[:3, :3].T
        estimator.estimateGround(np.column_stack([levelled, flat["intensity"][finite]]))
        ground = estimator.getGroundIndices()
        ground = ground[np.linalg.norm(points[ground], axis=1) <= max_range]
        base = levelled[ground] + T[:3, 3]
        centroid = base.mean(axis=0)
        _, vectors = np.linalg.eigh((base - centroid).T @ (base - centroid))
        normal = vectors[:, 0] if vectors[2, 0] > 0 else -vectors[:, 0]
        est_roll, est_pitch = roll_pitch_from_normal(normal)
        est_z = -float(normal @ centroid)
        timer.__exit__()
        errors.append((float(est_roll) - roll, float(est_pitch) - pitch, est_z - z))
    return timer, np.array(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=40)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--sim-seconds", type=float, default=10.0, help="simulated drive length (0 = skip)")
    args = parser.parse_args()

    poses = _poses(args.scans, args.seed)
    clouds = [vlp16_scan(r, p, z, seed=args.seed * 1000 + i) for i, (r, p, z) in enumerate(poses)]
    print(f"3-D lidar: {args.scans} synthetic VLP-16 scans of {clouds[0].size} points "
          f"({np.mean([np.isnan(c['x']).mean() for c in clouds]) * 100:.0f}% no return), boxwood rows")
    nominal = np.column_stack([-poses[:, 0], -poses[:, 1], NOMINAL_HEIGHT - poses[:, 2]])
    _report("no correction (nominal)", None, nominal)
    config = GroundConfig(lidar_to_base=MOUNT, nominal_height=NOMINAL_HEIGHT)
    ours_ms = None
    for method in ("mlesac", "ransac"):
        PoseCorrector(config).process(clouds[0], 1)  # warm-up (allocations, BLAS threads)
        corrector = PoseCorrector(replace(config, method=method))
        timer, errors = WallCpuTimer(), []
        for i, (cloud, (roll, pitch, z)) in enumerate(zip(clouds, poses)):
            with timer:
                _, est = corrector.process(cloud, (i + 1) * 100_000_000)
            errors.append((est.roll - roll, est.pitch - pitch, est.z - z))
        median = _report(f"PoseCorrector {method}", timer, np.array(errors))
        ours_ms = ours_ms or median
        print(f"    accepted {corrector.stats.get('accepted', 0)}/{args.scans}  stats {corrector.stats}")
    result = _patchwork(clouds, poses, config.max_range)
    if result is not None:
        _report("Patchwork++ + LS plane", result[0], result[1], ours_ms)

    line_poses = _poses(args.scans * 25, args.seed + 1)
    line_poses[:, 2] = NOMINAL_HEIGHT + 0.03  # constant height: the identifiable case (see roll_pitch_from_line)
    scans = [line_scan(r, p, z, seed=i) for i, (r, p, z) in enumerate(line_poses)]
    print(f"line scan: {len(scans)} scans of ~{scans[0].size} points, height constant (learnt from the average)")
    corrector = PoseCorrector(GroundConfig(sensor="linescan", lidar_to_base=LINE_MOUNT,
                                           nominal_height=NOMINAL_HEIGHT, min_inliers=30))
    timer, errors = WallCpuTimer(), []
    for i, (scan, (roll, pitch, z)) in enumerate(zip(scans, line_poses)):
        with timer:
            _, est = corrector.process(scan, (i + 1) * 25_000_000)
        errors.append((est.roll - roll, est.pitch - pitch, est.z - z))
    for first, last in ((0, 100), (len(scans) // 2, len(scans))):
        print(f"   scans {first}..{last} (height average over min(scans, {corrector.config.height_average_scans})):")
        _report("line scan, no correction", None, np.column_stack(
            [-line_poses[first:last, 0], -line_poses[first:last, 1], NOMINAL_HEIGHT - line_poses[first:last, 2]]))
        sub = WallCpuTimer()
        sub.wall, sub.cpu = timer.wall[first:last], timer.cpu[first:last]
        _report("PoseCorrector linescan", sub, np.array(errors[first:last]))
    if args.sim_seconds > 0:
        _bench_sim(args.sim_seconds, args.seed)


def _bench_sim(seconds: float, seed: int) -> None:
    """Simulated drives (weedseg_ros.sim.Simulator, rough boxwood field, true 6-DoF pose).

    Truth: roll/pitch (REP-103) and z of the true ``T_odom_base_link``, i.e. the chassis w.r.t. the level field
    datum, which the corrector measures through the local soil plane (furrows and potholes make the two differ
    slightly).  The sim's base_link lies on the wheel-contact plane, so the nominal height is 0.
    """
    try:
        from weedseg_ros.sim.config import sim_config
        from weedseg_ros.sim.simulator import Simulator
    except ImportError as err:
        print(f"simulated recording: weedseg_ros.sim not available ({err}), skipped")
        return
    from weedseg_ros.core.transforms import quaternion_to_rotation, rpy_from_rotation

    for sensor in ("vlp16", "linescan"):
        config = sim_config("boxwood", sensor, seconds=seconds, seed=seed)
        config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=True))
        sim = Simulator(config)
        frames = list(sim.lidar_frames())
        truth = sim.true_roll_pitch_z([sim.lidar_time(frame.index) for frame in frames])
        mount = tuple(config.vlp16.mount if sensor == "vlp16" else config.linescan.mount)
        clouds = [f.cloud if sensor == "vlp16" else f.scan.points for f in frames]
        print(f"simulated {sensor}: {len(frames)} scans over {seconds:g} s of the boxwood field (seed {seed}); "
              f"true roll/pitch std {np.rad2deg(truth[:, 0].std()):.2f}/{np.rad2deg(truth[:, 1].std()):.2f} deg, "
              f"z std {truth[:, 2].std() * 100:.2f} cm")
        _report("no correction (nominal)", None, np.column_stack([-truth[:, 0], -truth[:, 1], -truth[:, 2]]))
        base = GroundConfig(sensor="linescan" if sensor == "linescan" else "cloud3d", lidar_to_base=mount,
                            nominal_height=0.0, min_inliers=50 if sensor == "vlp16" else 30)
        imu_stamps, imu = sim.imu()
        imu_roll, imu_pitch, _ = rpy_from_rotation(quaternion_to_rotation(*imu.quaternion.T))
        variants = [("PoseCorrector mlesac", base), ("PoseCorrector ransac", replace(base, method="ransac")),
                    ("  + smoothing 0.5", replace(base, smoothing=0.5)),
                    ("  + range smoothing 4", replace(base, range_smoothing_window=4)),
                    ("  + IMU fuse 0.5", replace(base, imu_mode="fuse", imu_weight=0.5)),
                    ("  + IMU replace", replace(base, imu_mode="replace"))]
        ours_ms = None
        for label, cfg in variants:
            corrector = PoseCorrector(cfg)
            timer, errors = WallCpuTimer(), []
            next_imu = 0
            for frame, cloud, (roll, pitch, z) in zip(frames, clouds, truth):
                if cfg.imu_mode != "none":
                    while next_imu < len(imu_stamps) and imu_stamps[next_imu] <= frame.stamp_ns:
                        corrector.update_imu(int(imu_stamps[next_imu]), float(imu_roll[next_imu]),
                                             float(imu_pitch[next_imu]))
                        next_imu += 1
                with timer:
                    _, est = corrector.process(cloud, frame.stamp_ns)
                errors.append((est.roll - roll, est.pitch - pitch, est.z - z))
            skip = len(frames) // 4 if sensor == "linescan" else 0  # line scan: height average settling
            timer.wall, timer.cpu = timer.wall[skip:], timer.cpu[skip:]
            median = _report(label, timer, np.array(errors[skip:]))
            ours_ms = ours_ms or median
            rejected = corrector.stats.get("rejected", 0)
            if rejected:
                print(f"    rejected {rejected}/{len(frames)}: {corrector.stats}")
        if sensor == "vlp16":
            result = _patchwork(clouds, truth, base.max_range, mount=mount, nominal_height=0.0)
            if result is not None:
                _report("Patchwork++ + LS plane", result[0], result[1], ours_ms)


if __name__ == "__main__":
    with recorded(__file__):
        main()
