"""colouriser node with real rclpy: integrated cloud + image + camera info + odometry + ground -> coloured cloud."""

from __future__ import annotations

import array

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from test_node_harness import Harness
from weedseg_ros.core.camera import PinholeCamera
from weedseg_ros.core.transforms import make_transform, planar_transform, rpy_from_rotation
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.camera_info import model_to_camera_info
from weedseg_ros.msgs.geometry import matrix_to_pose
from weedseg_ros.msgs.image import array_to_image
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array, unpack_rgb
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.colouriser import ColouriserNode

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
WIDTH, HEIGHT = 64, 48
BASE_HEIGHT = 0.3
CAMERA_ABOVE_BASE = 0.7
ROBOT_X = 2.0
# Camera looking straight down: optical z = -z_base, optical x = -y_base, optical y = -x_base.
R_BASE_CAM = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
CAMERA = PinholeCamera(
    width=WIDTH, height=HEIGHT, K=np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]]), D=(0.0,) * 5,
    distortion_model="plumb_bob", R=np.eye(3), P=np.array([[50.0, 0, 32.0, 0], [0, 50.0, 24.0, 0], [0, 0, 1, 0]]),
)


def camera_to_base() -> list[float]:
    return [0.0, 0.0, CAMERA_ABOVE_BASE, *rpy_from_rotation(R_BASE_CAM)]


def image(stamp_ns: int) -> Image:
    """Left half (u < 32) red, right half green."""
    pixels = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    pixels[:, : WIDTH // 2, 0] = 255
    pixels[:, WIDTH // 2 :, 1] = 255
    return array_to_image(pixels, "rgb8", "camera_optical", stamp_ns)


def cloud(stamp_ns: int) -> PointCloud2:
    """Ground points under the robot (odom z = 0): y > 0 appear left in the image (red), y < 0 right (green)."""
    points = np.zeros(4, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
    points["x"] = ROBOT_X + np.array([-0.1, 0.1, -0.1, 0.1])
    points["y"] = [0.2, 0.2, -0.2, -0.2]
    points["intensity"] = [1, 2, 3, 4]
    return array_to_cloud(points, "odom", stamp_ns)


def odometry(stamp_ns: int) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.pose.pose = matrix_to_pose(planar_transform(ROBOT_X, 0.0, 0.0))
    return msg


def ground(stamp_ns: int) -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = "base_footprint"
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.pose = matrix_to_pose(make_transform(np.eye(3), (0.0, 0.0, BASE_HEIGHT)))
    return msg


def publish_set(harness: Harness, stamp_ns: int, info: CameraInfo | None = None, img: Image | None = None) -> None:
    node = harness.nodes[0]
    harness.deliver(node, "/camera/image_raw", img if img is not None else image(stamp_ns))
    harness.deliver(node, "/camera/camera_info", info if info is not None else model_to_camera_info(CAMERA, "camera_optical", stamp_ns))
    harness.deliver(node, "/weedseg/integrated", cloud(stamp_ns + 10 * MS))


def test_colours_points_restamps_image_and_drops_bad_sets(context):
    node = ColouriserNode(
        context=context,
        parameter_overrides=[Parameter("camera_to_base", value=camera_to_base()), Parameter("occlusion_test", value=False)],
    )
    harness = Harness(context, node)
    try:
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        images = harness.collect("/weedseg/coloured/image", Image)
        drops = node.diagnostics.drops_total
        harness.deliver(node, "/weedseg/ground", ground(T0))
        for i in range(11):
            harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS))

        publish_set(harness, T0 + 50 * MS)
        # A set whose camera info describes another image size.
        small = PinholeCamera(width=32, height=24, K=CAMERA.K / 2 + np.diag([0, 0, 0.5]), D=CAMERA.D,
                              distortion_model="plumb_bob", R=np.eye(3), P=CAMERA.P / 2)
        publish_set(harness, T0 + 250 * MS, info=model_to_camera_info(small, "camera_optical", T0 + 250 * MS))
        # A set whose image data is truncated.
        broken = image(T0 + 450 * MS)
        broken.data = array.array("B", bytes(broken.data)[:100])
        publish_set(harness, T0 + 450 * MS, img=broken)
        # A set whose camera info has a zero K.
        zero_k = model_to_camera_info(CAMERA, "camera_optical", T0 + 550 * MS)
        zero_k.k = [0.0] * 9
        publish_set(harness, T0 + 550 * MS, info=zero_k)
        # Good sets afterwards.
        publish_set(harness, T0 + 650 * MS)
        publish_set(harness, T0 + 850 * MS)
        # A bad image or camera info is refused on arrival, so it cannot take its cloud down with it: the cloud
        # of the truncated image (460 ms) is matched with the next good image and camera info instead.
        assert harness.spin_until(lambda: len(coloured) >= 3 and len(images) >= 3), (len(coloured), drops)
        assert drops.get("camera_info_size_mismatch") == 1, drops
        assert drops.get("malformed_image") == 1, drops
        assert drops.get("bad_camera_info") == 1, drops
        assert not any(reason.startswith("sync_") for reason in drops), drops  # passed-over inputs are no drops
        assert node.diagnostics.unmatched_total.get("sync_superseded", 0) >= 1

        first = coloured[0]
        assert first.header.frame_id == "odom"
        assert first.header.stamp == ns_to_stamp(T0 + 60 * MS)
        points = cloud_to_array(first)
        assert {"rgb", "u", "v", "intensity"} <= set(points.dtype.names)
        rgb = unpack_rgb(points["rgb"])
        left = points["y"] > 0
        assert np.all(rgb[left] == [255, 0, 0]) and np.all(rgb[~left] == [0, 255, 0])
        # u = cx - fx * y / depth (optical x = -y_base), depth = camera height above the ground.
        np.testing.assert_allclose(points["u"], 32.0 - 50.0 * points["y"] / (BASE_HEIGHT + CAMERA_ABOVE_BASE), atol=1e-3)
        # The matched image is republished with the cloud's stamp.
        assert images[0].header.stamp == ns_to_stamp(T0 + 60 * MS)
        assert images[0].header.frame_id == "camera_optical"
        assert bytes(images[0].data) == bytes(image(T0).data)
        assert [m.header.stamp for m in coloured[1:3]] == [ns_to_stamp(T0 + 460 * MS), ns_to_stamp(T0 + 660 * MS)]
    finally:
        harness.close()


def test_no_ground_pose_drops_with_reason(context):
    node = ColouriserNode(context=context, parameter_overrides=[Parameter("camera_to_base", value=camera_to_base())])
    harness = Harness(context, node)
    try:
        drops = node.diagnostics.drops_total
        for i in range(5):
            harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS))
        publish_set(harness, T0 + 50 * MS)
        publish_set(harness, T0 + 250 * MS)
        assert harness.spin_until(lambda: drops.get("no_ground_pose", 0) >= 1), drops
    finally:
        harness.close()


def test_bad_sync_parameter(context):
    with pytest.raises(ConfigError, match="parameter 'sync.lower_bounds'"):
        ColouriserNode(context=context, parameter_overrides=[Parameter("sync.lower_bounds", value=[0.0])])


def test_rectified_projection_on_the_raw_image_topic_is_warned_about(context, capfd):
    node = ColouriserNode(context=context, parameter_overrides=[Parameter("rectified", value=True)])
    node.destroy_node()
    assert "remap it to the rectified topic" in capfd.readouterr().err
    remapped = ColouriserNode(context=context, parameter_overrides=[Parameter("rectified", value=True)],
                              cli_args=["--ros-args", "-r", "/camera/image_raw:=/camera/image_rect_color"])
    remapped.destroy_node()
    assert "remap it to the rectified topic" not in capfd.readouterr().err
