"""Benchmark: colourise 100k lidar points onto a 640x480 image, with and without the occlusion test.

Scene: soil with three boxwood-sized balls, sampled like integrated line scans (dense along each scan
line, 1.5 cm between lines), a camera 1 m above the ground pitched 15 degrees.  Figures are medians
over repeated calls; the baseline, measured in the same run, is the least any colouriser must do:
transform, ``PinholeCamera.project`` and a nearest-pixel gather (no fields, no occlusion).

Run: ``python benchmarks/bench_colourise.py [--points N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Callable

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

from weedseg_ros.core.camera import PinholeCamera  # noqa: E402
from weedseg_ros.core.cloud import transform_points, xyz  # noqa: E402
from weedseg_ros.core.colourise import Colouriser, ColouriserConfig  # noqa: E402
from weedseg_ros.core.transforms import invert_transform, make_transform, rotation_from_rpy  # noqa: E402

from _timing import interleaved_median_ms  # noqa: E402
from _record import recorded  # noqa: E402

WIDTH, HEIGHT = 640, 480
BALLS = ((0.0, 0.1, 0.18), (-0.35, -0.05, 0.12), (0.3, -0.15, 0.22))  # (x, y, radius), resting on z=0


def scene(num_points: int, seed: int = 0) -> np.ndarray:
    """Structured cloud: soil scan lines every 1.5 cm, plus the balls' upper surfaces above the soil.

    The soil under each ball stays in the cloud (another scan saw it), so the occlusion test has work.
    """
    rng = np.random.default_rng(seed)
    lines = np.arange(-0.6, 0.6, 0.015)
    ball_fraction = sum(np.pi * r * r for _, _, r in BALLS) / (1.6 * 1.2)
    per_line = int(num_points / (1.0 + ball_fraction)) // lines.size
    x = np.tile(np.linspace(-0.8, 0.8, per_line), lines.size) + rng.normal(0, 0.001, per_line * lines.size)
    y = np.repeat(lines, per_line)
    parts = [np.stack([x, y, np.zeros_like(x)], 1)]
    for bx, by, radius in BALLS:
        inside = (x - bx) ** 2 + (y - by) ** 2 < radius**2
        height = np.sqrt(radius**2 - (x[inside] - bx) ** 2 - (y[inside] - by) ** 2)
        parts.append(np.stack([x[inside], y[inside], radius + height], 1))
    points = np.vstack(parts)[: num_points]
    cloud = np.zeros(points.shape[0], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"), ("ring", "u2")])
    cloud["x"], cloud["y"], cloud["z"] = points.T
    cloud["intensity"] = rng.uniform(0, 100, points.shape[0])
    return cloud[rng.permutation(points.shape[0])]


def camera_and_pose(distorted: bool) -> tuple[PinholeCamera, np.ndarray]:
    K = np.array([[500.0, 0.0, 319.5], [0.0, 500.0, 239.5], [0.0, 0.0, 1.0]])
    D = (-0.25, 0.08, 0.001, -0.001, 0.0) if distorted else ()
    P = np.array([[440.0, 0.0, 319.5, 0.0], [0.0, 440.0, 239.5, 0.0], [0.0, 0.0, 1.0, 0.0]])
    camera = PinholeCamera(WIDTH, HEIGHT, K, D, "plumb_bob", None, P)
    looking_down = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    T_odom_cam = make_transform(looking_down @ rotation_from_rpy(np.radians(15.0), 0.0, 0.0), [0.0, -0.1, 1.0])
    return camera, invert_transform(T_odom_cam)


def run(cloud: np.ndarray, image: np.ndarray, repeat: int, label: str) -> None:
    camera, T_cam_odom = camera_and_pose(distorted=True)

    def baseline() -> None:
        uv, valid = camera.project(transform_points(T_cam_odom, xyz(cloud)))
        rows = np.rint(uv[valid, 1]).astype(int).clip(0, HEIGHT - 1)
        cols = np.rint(uv[valid, 0]).astype(int).clip(0, WIDTH - 1)
        image[rows, cols]

    cases = {
        "no occlusion test": ColouriserConfig(occlusion_test=False),
        "occlusion test (defaults)": ColouriserConfig(),
        "occlusion, cell 1 px": ColouriserConfig(zbuffer_cell_px=1),
        "occlusion, cell 4 px": ColouriserConfig(zbuffer_cell_px=4),
        "occlusion, bilinear": ColouriserConfig(sampling="bilinear"),
        "occlusion, rectified": ColouriserConfig(rectified=True),
        "occlusion, drop_invalid": ColouriserConfig(drop_invalid=True),
    }
    colourisers = {name: Colouriser(config) for name, config in cases.items()}
    functions: dict[str, Callable[[], object]] = {"baseline": baseline}
    for name, colouriser in colourisers.items():
        functions[name] = (lambda c=colouriser: c.colourise(cloud, image, camera, T_cam_odom))
    medians = interleaved_median_ms(functions, repeat)
    base_ms = medians["baseline"]
    print(f"-- {label}")
    print(f"  {'baseline (transform + project + gather)':<40s} {base_ms:7.2f} ms   1.00x")
    for name, colouriser in colourisers.items():
        stats = colouriser.last_stats
        print(f"  {'colourise, ' + name:<40s} {medians[name]:7.2f} ms  {medians[name] / base_ms:5.2f}x"
              f"   in image {stats.in_image}, occluded {stats.occluded}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()

    cloud = scene(args.points)
    image = np.random.default_rng(1).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)
    print(f"points {cloud.size}, image {WIDTH}x{HEIGHT}, median of {args.repeat} interleaved rounds, "
          f"distorted raw camera unless noted")
    run(cloud, image, args.repeat, "BLAS threads as configured")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    # The (N, 3) @ (3, 3) products (transform_points, rectification) are slower with threaded BLAS on a
    # loaded 2-core machine; show the single-threaded figures too.
    with threadpool_limits(limits=1, user_api="blas"):
        run(cloud, image, args.repeat, "BLAS limited to 1 thread")


if __name__ == "__main__":
    with recorded(__file__):
        main()
