"""Benchmark: Image decode/encode and camera projection.

1. Decode a 1280x1024 ``bayer_rggb8`` Image to RGB with :func:`image_to_rgb` (OpenCV bilinear demosaic)
   against a straightforward numpy bilinear demosaic (masked 3x3 sums of shifted arrays) measured in the
   same run; both results are compared so the baseline is known to do the same job.
2. Encode a 1280x1024 rgb8 array with :func:`array_to_image` (one memcpy into ``array.array``) against
   assigning the numpy array to ``msg.data`` (rclpy's per-element path).
3. Project 100k points with :meth:`PinholeCamera.project` (raw with plumb_bob distortion, and rectified)
   against ``cv2.projectPoints`` on the same points.
4. Decode a 1280x1024 CompressedImage (JPEG q90, PNG) with :func:`compressed_to_rgb` (end-marker check,
   decode, BGR->RGB) against a bare ``cv2.imdecode`` of the same bytes (the floor), and the raw Bayer decode
   of item 1 (what the colouriser spends per image with ``image_transport`` raw vs compressed).

Figures are medians over repeats.  Run: ``python benchmarks/bench_image.py [--repeat R]``.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from weedseg_ros.core.camera import PinholeCamera  # noqa: E402
from weedseg_ros.msgs.image import (  # noqa: E402
    array_to_image,
    compressed_to_rgb,
    image_to_rgb,
    rgb_to_bayer,
    rgb_to_compressed_image,
)

from _timing import median_ms  # noqa: E402
from _record import recorded  # noqa: E402

WIDTH, HEIGHT = 1280, 1024


def numpy_bilinear_rggb(raw: np.ndarray) -> np.ndarray:
    """Reference bilinear demosaic of an RGGB mosaic in plain numpy (edges replicated)."""
    height, width = raw.shape
    rows, cols = np.mgrid[0:height, 0:width]
    masks = {
        0: ((rows % 2 == 0) & (cols % 2 == 0)),
        1: ((rows + cols) % 2 == 1),
        2: ((rows % 2 == 1) & (cols % 2 == 1)),
    }
    padded_raw = np.pad(raw.astype(np.float32), 1, mode="reflect")
    out = np.empty((height, width, 3), np.float32)
    for channel, mask in masks.items():
        padded_mask = np.pad(mask.astype(np.float32), 1, mode="reflect")
        values = padded_raw * padded_mask
        total = np.zeros((height, width), np.float32)
        weight = np.zeros((height, width), np.float32)
        kernel = ((1, 2, 1), (2, 4, 2), (1, 2, 1)) if channel != 1 else ((0, 1, 0), (1, 4, 1), (0, 1, 0))
        for dy in range(3):
            for dx in range(3):
                k = kernel[dy][dx]
                if k:
                    total += k * values[dy:dy + height, dx:dx + width]
                    weight += k * padded_mask[dy:dy + height, dx:dx + width]
        out[..., channel] = total / weight
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def test_scene(seed: int = 0) -> np.ndarray:
    """Smooth colour gradients with random patches: a plausible field image, not flat noise."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    rgb = np.stack([u / WIDTH * 200 + 30, 120 + 60 * np.sin(v / 40.0), (u + v) / (WIDTH + HEIGHT) * 150], -1)
    for _ in range(60):
        y, x = rng.integers(0, HEIGHT - 40), rng.integers(0, WIDTH - 40)
        rgb[y:y + 40, x:x + 40] = rng.uniform(0, 255, 3)
    return rgb.astype(np.uint8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()

    rgb = test_scene()
    msg = array_to_image(rgb_to_bayer(rgb, "rggb"), "bayer_rggb8", "camera", 1)
    ours = image_to_rgb(msg)
    baseline = numpy_bilinear_rggb(rgb_to_bayer(rgb, "rggb"))
    interior = (slice(2, -2), slice(2, -2))
    agreement = np.abs(ours[interior].astype(int) - baseline[interior].astype(int))
    t_ours = median_ms(lambda: image_to_rgb(msg), args.repeat)
    msg_raw = np.frombuffer(msg.data, np.uint8).reshape(HEIGHT, WIDTH)
    t_base = median_ms(lambda: numpy_bilinear_rggb(msg_raw), args.repeat)
    print(f"bayer_rggb8 {WIDTH}x{HEIGHT} -> RGB: image_to_rgb {t_ours:.2f} ms, numpy bilinear {t_base:.2f} ms, "
          f"speed-up x{t_base / t_ours:.1f} (outputs agree: median |diff| {np.median(agreement):.0f}, "
          f"99th pct {np.percentile(agreement, 99):.0f} grey levels)")

    t_encode = median_ms(lambda: array_to_image(rgb, "rgb8", "camera", 1), args.repeat)

    def naive_encode() -> Image:
        naive = Image()
        naive.height, naive.width, naive.encoding, naive.step = HEIGHT, WIDTH, "rgb8", WIDTH * 3
        naive.data = rgb.reshape(-1)
        return naive

    t_naive = median_ms(naive_encode, max(3, args.repeat // 5))
    print(f"rgb8 {WIDTH}x{HEIGHT} encode: array_to_image {t_encode:.2f} ms, msg.data = ndarray {t_naive:.1f} ms, "
          f"speed-up x{t_naive / t_encode:.0f}")

    rng = np.random.default_rng(1)
    points = rng.uniform([-3.0, -2.5, 0.5], [3.0, 2.5, 6.0], (100_000, 3))
    D = (-0.28, 0.07, 0.001, -0.0005, 0.01)
    camera = PinholeCamera.from_intrinsics(WIDTH, HEIGHT, 900.0, 905.0, 640.5, 511.2, D)
    t_raw = median_ms(lambda: camera.project(points), args.repeat)
    t_rect = median_ms(lambda: camera.project(points, rectified=True), args.repeat)
    K, dist = camera.K, np.asarray(D)
    t_cv = median_ms(lambda: cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, dist), args.repeat)
    print(f"project 100k points: raw+distortion {t_raw:.2f} ms, rectified {t_rect:.2f} ms, "
          f"cv2.projectPoints {t_cv:.2f} ms (ratio ours/cv2 raw {t_raw / t_cv:.2f}; ours also computes the valid mask)")

    for kind in ("jpeg", "png"):
        compressed = rgb_to_compressed_image(rgb, "camera", 1, image_format=kind, jpeg_quality=90)
        data = np.frombuffer(bytes(compressed.data), np.uint8)
        error = np.abs(compressed_to_rgb(compressed).astype(int) - rgb)
        t_decode = median_ms(lambda: compressed_to_rgb(compressed), args.repeat)
        t_floor = median_ms(lambda: cv2.imdecode(data, cv2.IMREAD_UNCHANGED), args.repeat)
        print(f"{kind} {WIDTH}x{HEIGHT} ({data.size / 1e3:.0f} kB) -> RGB: compressed_to_rgb {t_decode:.2f} ms, bare "
              f"cv2.imdecode {t_floor:.2f} ms (ratio {t_decode / t_floor:.2f}); raw bayer decode above {t_ours:.2f} ms; "
              f"median |diff| to the source {np.median(error):.0f}")


if __name__ == "__main__":
    with recorded(__file__):
        main()
