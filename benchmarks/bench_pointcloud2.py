"""Benchmark: PointCloud2 decode and encode.

1. Decode a 1M-point velodyne-layout cloud (22-byte points, organized 62500 firings x 16 rings, 10 % NaN)
   to (N, 3) float32 with :func:`cloud_xyz`, against a per-point ``struct.unpack_from`` loop.  The loop is
   measured on a 50k-point subset and scaled linearly to 1M (said in the output); both results are compared
   on that subset so the baseline is known to do the same job.  Target: >= 50x.
2. Encode 100k points with x, y, z, intensity, rgb, label into a PointCloud2 with :func:`array_to_cloud`,
   against assigning the packed numpy array to ``msg.data`` (rclpy's element-wise validation path, the
   known pitfall).  Target: < 5 ms median.

Figures are medians over repeats.  Run: ``python benchmarks/bench_pointcloud2.py [--repeat R]``.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array, cloud_xyz, pack_rgb  # noqa: E402

from _timing import median_ms  # noqa: E402
from _record import recorded  # noqa: E402

VELODYNE = np.dtype(
    {
        "names": ["x", "y", "z", "intensity", "ring", "time"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u2", "<f4"],
        "offsets": [0, 4, 8, 12, 16, 18],
        "itemsize": 22,
    }
)
DECODE_POINTS = 1_000_000
LOOP_SUBSET = 50_000
ENCODE_POINTS = 100_000


def velodyne_message(rng: np.random.Generator) -> PointCloud2:
    rings = 16
    cloud = np.zeros((DECODE_POINTS // rings, rings), dtype=VELODYNE)
    for name in ("x", "y", "z", "intensity", "time"):
        cloud[name] = rng.normal(size=cloud.shape).astype(np.float32)
    cloud["ring"] = np.arange(rings, dtype=np.uint16)
    no_return = rng.random(cloud.shape) < 0.1
    for name in ("x", "y", "z"):
        cloud[name][no_return] = np.nan
    return array_to_cloud(cloud, "velodyne", 1_700_000_000_000_000_000)


def struct_loop_xyz(data: bytes, point_step: int, count: int) -> np.ndarray:
    """The baseline: one struct.unpack_from per point."""
    out = []
    unpack = struct.Struct("<fff").unpack_from
    for index in range(count):
        out.append(unpack(data, index * point_step))
    return np.array(out, dtype=np.float32)


def encode_cloud(rng: np.random.Generator) -> np.ndarray:
    dtype = np.dtype([("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("rgb", "f4"), ("label", "u1")])
    cloud = np.zeros(ENCODE_POINTS, dtype=dtype)
    for name in ("x", "y", "z", "intensity"):
        cloud[name] = rng.normal(size=ENCODE_POINTS).astype(np.float32)
    cloud["rgb"] = pack_rgb(rng.integers(0, 256, size=(ENCODE_POINTS, 3), dtype=np.uint8))
    cloud["label"] = rng.integers(0, 4, size=ENCODE_POINTS, dtype=np.uint8)
    return cloud


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15, help="timed repetitions per figure (median reported)")
    args = parser.parse_args()
    rng = np.random.default_rng(2026)
    rows: list[tuple[str, str, str]] = []

    # 1. decode
    msg = velodyne_message(rng)
    data = bytes(msg.data)
    fast = cloud_xyz(msg)
    loop = struct_loop_xyz(data, msg.point_step, LOOP_SUBSET)
    if not np.array_equal(fast[:LOOP_SUBSET], loop, equal_nan=True):
        raise SystemExit("struct baseline and cloud_xyz disagree")
    xyz_ms = median_ms(lambda: cloud_xyz(msg), args.repeat)
    view_ms = median_ms(lambda: cloud_to_array(msg), args.repeat)
    copy_ms = median_ms(lambda: cloud_to_array(msg, copy=True), args.repeat)
    loop_ms_subset = median_ms(lambda: struct_loop_xyz(data, msg.point_step, LOOP_SUBSET), max(3, args.repeat // 5))
    loop_ms = loop_ms_subset * DECODE_POINTS / LOOP_SUBSET
    ratio = loop_ms / xyz_ms
    rows += [
        ("decode 1M velodyne -> (N,3) f32: cloud_xyz", f"{xyz_ms:9.2f} ms", ""),
        ("decode 1M velodyne: cloud_to_array (zero-copy view)", f"{view_ms:9.3f} ms", ""),
        ("decode 1M velodyne: cloud_to_array(copy=True)", f"{copy_ms:9.2f} ms", ""),
        (
            f"baseline struct.unpack loop ({LOOP_SUBSET // 1000}k measured, x{DECODE_POINTS // LOOP_SUBSET} scaled)",
            f"{loop_ms:9.1f} ms",
            "",
        ),
        ("speed-up cloud_xyz vs struct loop (target >= 50x)", f"{ratio:9.0f} x", "PASS" if ratio >= 50 else "FAIL"),
    ]

    # 2. encode
    cloud = encode_cloud(rng)
    encode_ms = median_ms(lambda: array_to_cloud(cloud, "odom", 1), max(args.repeat, 21))
    back = cloud_to_array(array_to_cloud(cloud, "odom", 1))
    if back.tobytes() != cloud.tobytes():
        raise SystemExit("array_to_cloud did not round-trip")

    def naive_encode() -> None:
        naive = PointCloud2()
        naive.data = cloud.view(np.uint8)  # rclpy validates and copies element by element

    naive_ms = median_ms(naive_encode, 3)
    rows += [
        ("encode 100k xyz+intensity+rgb+label: array_to_cloud", f"{encode_ms:9.2f} ms",
         "PASS" if encode_ms < 5.0 else "FAIL"),
        ("baseline msg.data = numpy uint8 array (rclpy path)", f"{naive_ms:9.1f} ms", ""),
        ("speed-up array_to_cloud vs numpy assignment", f"{naive_ms / encode_ms:9.0f} x", ""),
    ]

    width = max(len(r[0]) for r in rows)
    print(f"{'PointCloud2 benchmark':<{width}}  {'median':>12}  target")
    print("-" * (width + 22))
    for label, value, verdict in rows:
        print(f"{label:<{width}}  {value:>12}  {verdict}")


if __name__ == "__main__":
    with recorded(__file__):
        main()
