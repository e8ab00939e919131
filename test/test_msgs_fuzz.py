"""Seeded fuzzing of the message converters: every malformed variant must give a correct result or the typed error.

Each test starts from a valid duck-typed message (the shape rosbags produces), applies 1-3 random mutations
(wrong types, negative/huge sizes, NaN/inf, truncated or oversized arrays, unknown strings) and calls the
converter.  A success is checked against an independent reference computed here from the mutated message;
an exception must be the converter's documented error class.  Anything else (IndexError, TypeError,
ZeroDivisionError, numpy errors, ...) fails the test.  300 variants per converter, 1,200 in all.
"""

from __future__ import annotations

import copy
import types

import numpy as np
import pytest

from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.transforms import check_transform
from weedseg_ros.errors import CameraInfoError, ImageFormatError, LaserScanFormatError, StampError, TransformError
from weedseg_ros.msgs.camera_info import camera_info_to_model
from weedseg_ros.msgs.geometry import odometry_to_matrix
from weedseg_ros.msgs.image import ENCODINGS, image_to_array, image_to_rgb
from weedseg_ros.msgs.laserscan import scan_to_cloud

VARIANTS = 300
NS = types.SimpleNamespace


def _weird_value(rng: np.random.Generator) -> object:
    """One value from a pool of things that break naive converters."""
    pool = [
        0, 1, 2, 3, -1, -(2**31), 2**31, 2**32, 2**40, 7, 1000,
        0.0, 0.5, -0.5, 3.0, float("nan"), float("inf"), float("-inf"), 1e308, -1e-300,
        True, False, None, "", "abc", "rgb8", "bayer_rggb8", "plumb_bob", "equidistant", b"\x00\x01",
        [], [1, 2, 3], [[1.0, 2.0], [3.0, 4.0]], (0.0,) * 9, (1.0,) * 12, object(),
    ]
    kind = rng.integers(0, 4)
    if kind == 0:
        return pool[rng.integers(0, len(pool))]
    if kind == 1:
        return rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8)
    if kind == 2:
        values = rng.normal(0, 10, rng.integers(0, 20))
        values[rng.random(values.size) < 0.1] = np.nan
        return values
    return int(rng.integers(-5, 100))


def _mutate(msg: NS, paths: list[tuple[str, ...]], rng: np.random.Generator) -> NS:
    variant = copy.deepcopy(msg)
    for _ in range(rng.integers(1, 4)):
        path = paths[rng.integers(0, len(paths))]
        target = variant
        for name in path[:-1]:
            target = getattr(target, name, None)
        if not isinstance(target, NS):
            continue  # an earlier mutation replaced the parent: nothing left to mutate there
        if rng.random() < 0.1:
            if hasattr(target, path[-1]):
                delattr(target, path[-1])
            continue
        current = getattr(target, path[-1], None)
        plausible = rng.random() < 0.5
        setattr(target, path[-1], _perturbed(current, rng) if plausible else _weird_value(rng))
    return variant


def _perturbed(value: object, rng: np.random.Generator) -> object:
    """A near-miss of a valid value: off-by-a-few integers, scaled floats, arrays a little short/long/noisy."""
    if isinstance(value, (bool, np.bool_)):
        return not value
    if isinstance(value, (int, np.integer)):
        return int(value) + int(rng.integers(-2, 3))
    if isinstance(value, (float, np.floating)):
        return float(value) * float(rng.uniform(-1.5, 1.5))
    if isinstance(value, np.ndarray) and value.size:
        change = rng.integers(0, 3)
        if change == 0:
            return value[: rng.integers(0, value.size)]
        if change == 1:
            return np.concatenate([value, value[: rng.integers(1, 4)]])
        noisy = value.astype(np.float64) * rng.uniform(0.8, 1.2, value.shape)
        return noisy.astype(value.dtype) if value.dtype.kind == "f" else value[::-1].copy()
    return _weird_value(rng)


# ---------------------------------------------------------------- Image

def _image_reference(msg: NS) -> np.ndarray:
    """Row bytes of the image, sliced per row from data at multiples of step (independent of the converter)."""
    info = ENCODINGS[msg.encoding]
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    row_bytes = msg.width * info.bytes_per_pixel
    return np.stack([data[r * msg.step: r * msg.step + row_bytes] for r in range(msg.height)])


def test_fuzz_image() -> None:
    rng = np.random.default_rng(20261213)
    paths = [("encoding",), ("height",), ("width",), ("step",), ("is_bigendian",), ("data",)]
    successes = 0
    for i in range(VARIANTS):
        encoding = sorted(ENCODINGS)[i % len(ENCODINGS)]
        width, height = int(rng.integers(2, 9)), int(rng.integers(2, 7))
        step = width * ENCODINGS[encoding].bytes_per_pixel + int(rng.integers(0, 3))
        base = NS(encoding=encoding, height=height, width=width, step=step, is_bigendian=0,
                  data=rng.integers(0, 256, step * height, dtype=np.uint8))
        msg = _mutate(base, paths, rng)
        try:
            pixels = image_to_array(msg)
        except ImageFormatError:
            continue
        info = ENCODINGS[msg.encoding]
        assert pixels.shape[:2] == (msg.height, msg.width) and pixels.dtype.isnative
        assert pixels.dtype.kind == info.dtype.kind and pixels.dtype.itemsize == info.dtype.itemsize
        wire = pixels.astype(info.dtype.newbyteorder(">" if getattr(msg, "is_bigendian", 0) else "<"))
        np.testing.assert_array_equal(wire.reshape(msg.height, -1).view(np.uint8), _image_reference(msg))
        try:
            rgb = image_to_rgb(msg)
        except ImageFormatError:
            assert (info.colour == "data" or (info.colour.startswith("bayer") and min(msg.width, msg.height) < 2)
                    or (info.colour in ("uyvy", "yuyv") and msg.width % 2 == 1))
        else:
            assert rgb.shape == (msg.height, msg.width, 3) and rgb.dtype == np.uint8
        successes += 1
    assert 0 < successes < VARIANTS


# ---------------------------------------------------------------- CameraInfo

def _camera_info(rng: np.random.Generator) -> NS:
    model = ["plumb_bob", "rational_polynomial", "equidistant"][rng.integers(0, 3)]
    n = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}[model]
    fx = float(rng.uniform(200, 1200))
    k = np.array([fx, 0, 320, 0, fx, 240, 0, 0, 1], dtype=np.float64)
    return NS(
        height=480, width=640, distortion_model=model, d=rng.normal(0, 0.05, n), k=k,
        r=np.eye(3).reshape(-1), p=np.array([fx, 0, 320, 0, 0, fx, 240, 0, 0, 0, 1, 0], dtype=np.float64),
        binning_x=0, binning_y=0, roi=NS(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def test_fuzz_camera_info() -> None:
    rng = np.random.default_rng(7)
    paths = [("height",), ("width",), ("distortion_model",), ("d",), ("k",), ("r",), ("p",), ("binning_x",),
             ("binning_y",), ("roi", "x_offset"), ("roi", "y_offset"), ("roi", "width"), ("roi", "height")]
    points = rng.uniform([-3, -3, -1], [3, 3, 6], (500, 3))
    successes = 0
    for _ in range(VARIANTS):
        msg = _mutate(_camera_info(rng), paths, rng)
        try:
            cam = camera_info_to_model(msg)
        except CameraInfoError:
            continue
        assert isinstance(cam, PinholeCamera)
        np.testing.assert_array_equal(cam.K.reshape(-1), np.asarray(msg.k, dtype=np.float64))
        for rectified in (False, True):
            try:
                uv, valid = cam.project(points, rectified=rectified)
            except CameraInfoError:
                assert rectified and (not np.any(cam.P) or cam.P[0, 0] <= 0 or cam.P[1, 1] <= 0)
                continue
            width, height = cam.image_size
            inside = uv[valid]
            assert np.all(np.isfinite(inside)) and np.all(inside >= -0.5)
            assert np.all(inside[:, 0] < width - 0.5) and np.all(inside[:, 1] < height - 0.5)
            assert np.all(points[valid, 2] > 0) or rectified
        successes += 1
    assert 0 < successes < VARIANTS


# ---------------------------------------------------------------- LaserScan

def test_fuzz_laserscan() -> None:
    rng = np.random.default_rng(11)
    paths = [("angle_min",), ("angle_max",), ("angle_increment",), ("time_increment",), ("scan_time",),
             ("range_min",), ("range_max",), ("ranges",), ("intensities",)]
    successes = 0
    for _ in range(VARIANTS):
        n = int(rng.integers(0, 50))
        ranges = rng.uniform(0, 12, n).astype(np.float32)
        ranges[rng.random(n) < 0.2] = np.inf
        base = NS(angle_min=-1.0, angle_max=1.0, angle_increment=2.0 / max(n - 1, 1), time_increment=1e-4,
                  scan_time=0.1, range_min=0.2, range_max=10.0, ranges=ranges,
                  intensities=rng.uniform(0, 100, n if rng.random() < 0.5 else 0).astype(np.float32))
        msg = _mutate(base, paths, rng)
        try:
            cloud = scan_to_cloud(msg)
        except LaserScanFormatError:
            continue
        with np.errstate(invalid="ignore", over="ignore"):
            source = np.asarray(msg.ranges, dtype=np.float32).reshape(-1)
            expected = source[np.isfinite(source) & (source >= np.float32(msg.range_min)) & (source <= np.float32(msg.range_max))]
        np.testing.assert_array_equal(cloud["range"], expected)
        np.testing.assert_allclose(np.hypot(cloud["x"], cloud["y"]), cloud["range"], rtol=1e-4, atol=1e-5)
        assert np.all(cloud["z"] == 0) and np.all(cloud["time"] >= 0)
        successes += 1
    assert 0 < successes < VARIANTS


# ---------------------------------------------------------------- Odometry

def test_fuzz_odometry() -> None:
    rng = np.random.default_rng(13)
    paths = [("header", "stamp", "sec"), ("header", "stamp", "nanosec"), ("pose", "pose", "position", "x"),
             ("pose", "pose", "position", "y"), ("pose", "pose", "position", "z"), ("pose", "pose", "orientation", "x"),
             ("pose", "pose", "orientation", "y"), ("pose", "pose", "orientation", "z"),
             ("pose", "pose", "orientation", "w"), ("pose", "pose")]
    successes = 0
    for _ in range(VARIANTS):
        q = rng.normal(size=4)
        base = NS(
            header=NS(stamp=NS(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9))), frame_id="odom"),
            pose=NS(pose=NS(position=NS(x=float(rng.normal()), y=float(rng.normal()), z=0.0),
                            orientation=NS(x=q[0], y=q[1], z=q[2], w=q[3]))),
        )
        msg = _mutate(base, paths, rng)
        try:
            stamp_ns, T = odometry_to_matrix(msg)
        except (TransformError, StampError):
            continue
        assert stamp_ns == int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
        check_transform(T)
        position = msg.pose.pose.position
        np.testing.assert_array_equal(T[:3, 3], [position.x, position.y, position.z])
        successes += 1
    assert 0 < successes < VARIANTS


@pytest.mark.parametrize("seed", range(3))
def test_mutator_really_breaks_messages(seed: int) -> None:
    """Guard against a fuzzer that only produces valid messages: most image variants must be rejected."""
    rng = np.random.default_rng(seed)
    base = NS(encoding="rgb8", height=4, width=4, step=12, is_bigendian=0, data=np.zeros(48, np.uint8))
    rejected = 0
    for _ in range(50):
        try:
            image_to_array(_mutate(base, [("height",), ("width",), ("step",), ("data",), ("encoding",)], rng))
        except ImageFormatError:
            rejected += 1
    assert rejected > 25
