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


def test_fuzz_compressed_image() -> None:
    """Damaged JPEG / PNG streams (cut, extended, bytes flipped, odd formats): an RGB image or ImageFormatError."""
    from weedseg_ros.msgs.image import check_compressed_image, compressed_to_rgb, rgb_to_compressed_image

    rng = np.random.default_rng(20261216)
    pixels = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    encoded = {kind: np.frombuffer(bytes(rgb_to_compressed_image(pixels, "c", 1, image_format=kind).data), np.uint8)
               for kind in ("jpeg", "png")}
    decoded = refused = 0
    for i in range(VARIANTS):
        kind = ("jpeg", "png")[i % 2]
        base = NS(format=f"rgb8; {kind} compressed bgr8", data=encoded[kind].copy())
        msg = _mutate(base, [("format",), ("data",)], rng)
        data = getattr(msg, "data", None)
        if isinstance(data, np.ndarray) and data.dtype == np.uint8 and data.size > 8 and rng.random() < 0.5:
            flips = rng.integers(8, msg.data.size, int(rng.integers(1, 6)))  # past the signature
            msg.data = msg.data.copy()
            msg.data[flips] ^= rng.integers(1, 256, flips.size, dtype=np.uint8)
        try:
            check_compressed_image(msg)
            rgb = compressed_to_rgb(msg)
        except ImageFormatError:
            refused += 1
            continue
        assert rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.dtype == np.uint8 and min(rgb.shape[:2]) > 0
        decoded += 1
    assert decoded > 20 and refused > 20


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


# ---------------------------------------------------------------- a valid message after garbage, through a node
#
# The converters are called by nodes that keep state (synchroniser queues, odometry history, the newest scan
# stamp).  Fuzzed messages the converters refuse are fed to the real rclpy node, all stamped like the valid
# message that follows: each must be dropped and counted, and leave nothing behind that would keep the valid
# message from being used, or make it come out wrong.

def _ros_copy(variant: NS, msg: object) -> bool:
    """Copy a (mutated) duck-typed message into the rclpy message ``msg``; False if a value does not fit its
    ROS type (rclpy refuses it: such a message cannot be sent).  Fields the mutation deleted keep their default.

    rclpy checks field types only when asked (``check_fields``; unchecked, an ill-typed field can crash the
    serializer), so the checks are switched on for ``msg`` and each sub-message filled."""
    import array

    msg._check_fields = True
    for name, value in vars(variant).items():
        if isinstance(value, NS):
            if not hasattr(msg, name) or not _ros_copy(value, getattr(msg, name)):
                return False
            continue
        candidates = [value]
        if isinstance(value, np.ndarray):
            candidates = [array.array("B", value.tobytes())] if value.dtype == np.uint8 else [value, value.tolist()]
        for candidate in candidates:
            try:
                setattr(msg, name, candidate)
                break
            except (AssertionError, TypeError, ValueError, OverflowError, AttributeError):
                continue
        else:
            return False
    return True


def _garbage(make_base, paths, msg_type, refused, rng: np.random.Generator, count: int, prepare=None) -> list:
    """``count`` rclpy messages of ``msg_type`` mutated from ``make_base()`` for which ``refused(msg)`` holds.

    Each is taken through the wire format, so it is exactly the message a subscriber receives."""
    from rclpy.serialization import deserialize_message, serialize_message

    found = []
    for _ in range(3000):
        msg = msg_type()
        if prepare is not None:
            prepare(msg)
        if not _ros_copy(_mutate(make_base(), paths, rng), msg):
            continue
        msg = deserialize_message(serialize_message(msg), msg_type)
        if refused(msg):
            found.append(msg)
            if len(found) == count:
                return found
    raise AssertionError(f"the mutator made only {len(found)} refused {msg_type.__name__} messages")


def _raises(function, *errors):
    def refused(msg) -> bool:
        try:
            function(msg)
        except errors:
            return True
        return False
    return refused


def test_colouriser_after_fuzzed_images_and_camera_infos_colours_the_next_valid_set(context):
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from test_node_colouriser import (BASE_HEIGHT, CAMERA_ABOVE_BASE, MS, T0, colouriser, ground_and_odometry, image,
                                      publish_set)
    from test_node_harness import Harness
    from weedseg_ros.msgs.image import check_colour_image
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array, unpack_rgb
    from weedseg_ros.msgs.time import ns_to_stamp

    rng = np.random.default_rng(20261214)
    stamp = T0 + 50 * MS
    good = image(stamp)

    def image_base() -> NS:
        return NS(encoding=good.encoding, height=good.height, width=good.width, step=good.step,
                  is_bigendian=good.is_bigendian, data=np.frombuffer(bytes(good.data), np.uint8).copy())

    images = _garbage(image_base, [("encoding",), ("height",), ("width",), ("step",), ("is_bigendian",), ("data",)],
                      Image, _raises(check_colour_image, ImageFormatError), rng, 10)
    info_paths = [("height",), ("width",), ("distortion_model",), ("d",), ("k",), ("r",), ("p",), ("binning_x",),
                  ("binning_y",), ("roi", "x_offset"), ("roi", "y_offset"), ("roi", "width"), ("roi", "height")]
    infos = _garbage(lambda: _camera_info(rng), info_paths, CameraInfo, _raises(camera_info_to_model, CameraInfoError),
                     rng, 10)
    node = colouriser(context)
    harness = Harness(context, node)
    try:
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        ground_and_odometry(harness)
        for topic, msgs in (("/camera/image_raw", images), ("/camera/camera_info", infos)):
            for msg in msgs:
                msg.header.frame_id, msg.header.stamp = "camera_optical", ns_to_stamp(stamp)
                harness.deliver(node, topic, msg)
        drops = node.diagnostics.drops_total
        assert drops == {"malformed_image": len(images), "bad_camera_info": len(infos)}, drops
        publish_set(harness, stamp)  # the valid image and camera info at the garbage's stamp, the cloud 10 ms on
        publish_set(harness, stamp + 200 * MS)  # completes the first set
        assert harness.spin_until(lambda: coloured), drops
        assert coloured[0].header.stamp == ns_to_stamp(stamp + 10 * MS)
        points = cloud_to_array(coloured[0])
        rgb = unpack_rgb(points["rgb"])
        left = points["y"] > 0
        assert np.all(rgb[left] == [255, 0, 0]) and np.all(rgb[~left] == [0, 255, 0])
        np.testing.assert_allclose(points["u"], 32.0 - 50.0 * points["y"] / (BASE_HEIGHT + CAMERA_ABOVE_BASE), atol=1e-3)
        assert drops == {"malformed_image": len(images), "bad_camera_info": len(infos)}, drops
    finally:
        harness.close()


def test_scan_integrator_after_fuzzed_odometry_places_a_waiting_scan_with_the_next_valid_pose(context):
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import PointCloud2

    from test_node_harness import Harness
    from test_node_scan_integrator import MS, T0, odometry, scan, x_of_tag
    from weedseg_ros.msgs.time import ns_to_stamp
    from weedseg_ros.nodes.node import header_stamp_ns
    from weedseg_ros.nodes.scan_integrator import ScanIntegratorNode

    stamp = T0 + 100 * MS
    rng = np.random.default_rng(20261215)

    def odometry_base() -> NS:
        sec, nanosec = divmod(stamp, 10**9)
        return NS(header=NS(stamp=NS(sec=sec, nanosec=nanosec)),
                  pose=NS(pose=NS(position=NS(x=0.1, y=0.0, z=0.0), orientation=NS(x=0.0, y=0.0, z=0.0, w=1.0))))

    def prepare(msg) -> None:
        msg.header.frame_id, msg.child_frame_id = "odom", "base_link"

    def refused(msg) -> bool:
        return _raises(odometry_to_matrix, TransformError, StampError)(msg) or _raises(header_stamp_ns, StampError)(msg)

    paths = [("header", "stamp", "sec"), ("header", "stamp", "nanosec"), ("pose", "pose", "position", "x"),
             ("pose", "pose", "position", "y"), ("pose", "pose", "position", "z"), ("pose", "pose", "orientation", "x"),
             ("pose", "pose", "orientation", "y"), ("pose", "pose", "orientation", "z"),
             ("pose", "pose", "orientation", "w")]
    garbage = _garbage(odometry_base, paths, Odometry, refused, rng, 8, prepare)
    beyond = odometry(stamp, 5.0)  # a nanosec beyond 1e9 (2.1 s): would be a pose 2 s in the future
    beyond.header.stamp.nanosec = 2**31
    unstamped = odometry(stamp, 0.1)  # a driver that does not set header.stamp
    unstamped.header.stamp.sec, unstamped.header.stamp.nanosec = 0, 0
    garbage += [beyond, unstamped]
    node = ScanIntegratorNode(context=context)
    harness = Harness(context, node)
    try:
        integrated = harness.collect("/weedseg/integrated", PointCloud2)
        harness.deliver(node, "/odom", odometry(T0, 0.0))
        harness.deliver(node, "/weedseg/levelled", scan(T0 + 50 * MS, 7))  # waits for odometry after 50 ms
        for msg in garbage:
            harness.deliver(node, "/odom", msg)
        drops = node.diagnostics.drops_total
        assert sum(drops.values()) == len(garbage) and set(drops) <= {"bad_transform", "bad_stamp"}, drops
        assert integrated == [] and len(node.history) == 1
        harness.deliver(node, "/odom", odometry(stamp, 0.1))
        assert harness.spin_until(lambda: integrated), drops
        assert integrated[0].header.stamp == ns_to_stamp(T0 + 50 * MS)
        np.testing.assert_allclose(x_of_tag(integrated[0], 7), 1.05, atol=1e-5)  # halfway between the valid poses
        assert sum(drops.values()) == len(garbage), drops
    finally:
        harness.close()


def test_pose_corrector_after_fuzzed_laser_scans_levels_the_next_valid_scan(context):
    import math

    from rclpy.parameter import Parameter
    from sensor_msgs.msg import LaserScan, PointCloud2

    from test_node_harness import Harness
    from test_node_pose_corrector import BASE_HEIGHT, LIDAR_HEIGHT, T0, line_scan, make_node
    from weedseg_ros.core.ground import GroundConfig, PoseCorrector
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import ns_to_stamp

    pitch, stamp = 0.6, T0 + 100_000_000
    good = line_scan(stamp, pitch)
    rng = np.random.default_rng(20261216)

    def scan_base() -> NS:
        return NS(angle_min=good.angle_min, angle_max=good.angle_max, angle_increment=good.angle_increment,
                  time_increment=1e-4, scan_time=0.1, range_min=good.range_min, range_max=good.range_max,
                  ranges=np.asarray(good.ranges, np.float32).copy(), intensities=np.zeros(0, np.float32))

    def refused(msg) -> bool:  # refused by the converter, or no valid return to fit (the stage refuses that)
        try:
            return scan_to_cloud(msg).size == 0
        except LaserScanFormatError:
            return True

    paths = [("angle_min",), ("angle_max",), ("angle_increment",), ("time_increment",), ("scan_time",),
             ("range_min",), ("range_max",), ("ranges",), ("intensities",)]
    garbage = _garbage(scan_base, paths, LaserScan, refused, rng, 12)
    sky = line_scan(stamp, pitch)  # no return at all (pointing at the sky): decodes to an empty scan
    sky.ranges = [math.inf] * len(sky.ranges)
    garbage.append(sky)
    node = make_node(context, Parameter("sensor", value="linescan"), Parameter("min_inliers", value=20),
                     Parameter("lidar_to_base", value=[0.0, 0.0, LIDAR_HEIGHT, 0.0, pitch, 0.0]))
    harness = Harness(context, node)
    try:
        levelled = harness.collect("/weedseg/levelled", PointCloud2)
        for msg in garbage:
            msg.header.frame_id, msg.header.stamp = "laser", ns_to_stamp(stamp)
            harness.deliver(node, "/scan", msg)
        drops = node.diagnostics.drops_total
        assert sum(drops.values()) == len(garbage) and set(drops) <= {"malformed_scan", "malformed_message"}, drops
        assert drops.get("malformed_message", 0) >= 1  # at least the scan of the sky reached the stage
        harness.deliver(node, "/scan", good)
        assert harness.spin_until(lambda: levelled), drops
        assert levelled[0].header.stamp == ns_to_stamp(stamp)
        config = GroundConfig(sensor="linescan", min_inliers=20, nominal_height=BASE_HEIGHT,
                              lidar_to_base=(0.0, 0.0, LIDAR_HEIGHT, 0.0, pitch, 0.0))
        expected, estimate = PoseCorrector(config).process(scan_to_cloud(good), stamp)
        assert estimate.accepted
        out = cloud_to_array(levelled[0])
        assert out.size == expected.size == len(good.ranges)
        for name in ("x", "y", "z", "range", "angle"):
            np.testing.assert_allclose(out[name], expected[name], atol=1e-6, err_msg=name)
        assert sum(drops.values()) == len(garbage), drops
    finally:
        harness.close()
