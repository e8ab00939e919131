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
from weedseg_ros.core.transforms import make_transform, planar_transform, rotation_from_rpy, rpy_from_rotation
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


def colouriser(context, *extra: Parameter) -> ColouriserNode:
    """The node with the test camera's calibration and no occlusion test (the test clouds are a few points)."""
    return ColouriserNode(context=context, parameter_overrides=[
        Parameter("camera_to_base", value=camera_to_base()), Parameter("occlusion_test", value=False), *extra])


def ground_and_odometry(harness: Harness, poses: int = 11) -> None:
    """The ground pose at T0 and ``poses`` odometry poses 100 ms apart from T0, into the harness's colouriser."""
    node = harness.nodes[0]
    harness.deliver(node, "/weedseg/ground", ground(T0))
    for i in range(poses):
        harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS))


def publish_set(harness: Harness, stamp_ns: int, info: CameraInfo | None = None, img: Image | None = None) -> None:
    node = harness.nodes[0]
    harness.deliver(node, "/camera/image_raw", img if img is not None else image(stamp_ns))
    harness.deliver(node, "/camera/camera_info", info if info is not None else model_to_camera_info(CAMERA, "camera_optical", stamp_ns))
    harness.deliver(node, "/weedseg/integrated", cloud(stamp_ns + 10 * MS))


def test_colours_points_restamps_image_and_drops_bad_sets(context):
    node = colouriser(context)
    harness = Harness(context, node)
    try:
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        images = harness.collect("/weedseg/coloured/image", Image)
        drops = node.diagnostics.drops_total
        ground_and_odometry(harness)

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


def test_a_camera_info_with_a_rectification_r_is_said_once_naming_rectified(context, capfd):
    """A stereo / KITTI-style CameraInfo whose R is not identity, with ``rectified: false``: the raw projection uses
    K and D only, so the colours may be off by R; the node says so once (event + log) and still colours."""
    stereo = PinholeCamera(width=WIDTH, height=HEIGHT, K=CAMERA.K, D=CAMERA.D, distortion_model="plumb_bob",
                           R=make_transform(rotation_from_rpy(0.0, 0.01, 0.005), (0, 0, 0))[:3, :3], P=CAMERA.P)
    for rectified, expected in ((False, {"camera_rectification_ignored": 1}), (True, {})):
        node = colouriser(context, Parameter("rectified", value=rectified))
        harness = Harness(context, node)
        try:
            coloured = harness.collect("/weedseg/coloured", PointCloud2)
            ground_and_odometry(harness, 8)
            for k in range(3):
                stamp = T0 + (50 + 200 * k) * MS
                publish_set(harness, stamp, info=model_to_camera_info(stereo, "camera_optical", stamp))
            assert harness.spin_until(lambda: len(coloured) >= 2), node.diagnostics.drops_total
            events = {k: v for k, v in node.diagnostics.events_total.items() if k.startswith("camera_")}
            assert events == expected, events
            logged = capfd.readouterr().err
            assert ("rectified is false" in logged and "set rectified: true" in logged) == (not rectified), logged
        finally:
            harness.close()


def test_inputs_in_a_wrong_frame_are_dropped_as_wrong_frame_and_good_data_still_goes_through(context):
    """The integrated cloud must be in odom_frame, the ground pose in footprint_frame and odometry odom -> base_link
    (a leading '/' of ROS 1 era drivers is ignored); anything else is dropped (``wrong_frame``), never used."""
    node = colouriser(context)
    harness = Harness(context, node)
    try:
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        drops = node.diagnostics.drops_total
        wrong_ground = ground(T0)
        wrong_ground.header.frame_id = "base_link"
        harness.deliver(node, "/weedseg/ground", wrong_ground)
        assert drops == {"wrong_frame": 1} and node.T_footprint_base is None
        harness.deliver(node, "/weedseg/ground", ground(T0))
        wrong_odometry = odometry(T0)
        wrong_odometry.header.frame_id = "map"
        harness.deliver(node, "/odom", wrong_odometry)
        assert drops == {"wrong_frame": 2} and len(node.history) == 0
        for i in range(11):
            harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS))

        # A set whose cloud is in base_footprint (a levelled scan sent to the wrong topic) ...
        harness.deliver(node, "/camera/image_raw", image(T0 + 50 * MS))
        harness.deliver(node, "/camera/camera_info", model_to_camera_info(CAMERA, "camera_optical", T0 + 50 * MS))
        wrong_cloud = cloud(T0 + 60 * MS)
        wrong_cloud.header.frame_id = "base_footprint"
        harness.deliver(node, "/weedseg/integrated", wrong_cloud)
        assert drops == {"wrong_frame": 3}, drops
        # ... then good sets: one with a ROS 1 style '/odom' frame id, which is the odom frame.
        publish_set(harness, T0 + 250 * MS)
        harness.deliver(node, "/camera/image_raw", image(T0 + 450 * MS))
        harness.deliver(node, "/camera/camera_info", model_to_camera_info(CAMERA, "camera_optical", T0 + 450 * MS))
        slashed = cloud(T0 + 460 * MS)
        slashed.header.frame_id = "/odom"
        harness.deliver(node, "/weedseg/integrated", slashed)
        publish_set(harness, T0 + 650 * MS)
        assert harness.spin_until(lambda: len(coloured) >= 2), (len(coloured), drops)
        assert [m.header.stamp for m in coloured[:2]] == [ns_to_stamp(T0 + 260 * MS), ns_to_stamp(T0 + 460 * MS)]
        assert all(m.header.frame_id == "odom" for m in coloured)
        points = cloud_to_array(coloured[0])
        rgb = unpack_rgb(points["rgb"])
        left = points["y"] > 0
        assert np.all(rgb[left] == [255, 0, 0]) and np.all(rgb[~left] == [0, 255, 0])  # coloured with the good pose
        # The dropped cloud's image and camera info (50 ms) had no cloud within sync.max_interval: lost with it.
        assert drops == {"wrong_frame": 3, "sync_interval_too_long": 2}, drops
    finally:
        harness.close()


def test_sets_beyond_wait_queue_size_waiting_for_odometry_drop_the_oldest_counted(context):
    """``wait_queue_size`` matched sets may wait for odometry at their image stamp; one more drops the oldest
    (``odometry_wait_overflow``), and the others are coloured once odometry catches up."""
    node = colouriser(context, Parameter("wait_queue_size", value=2))
    harness = Harness(context, node)
    try:
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        drops = node.diagnostics.drops_total
        harness.deliver(node, "/weedseg/ground", ground(T0))
        harness.deliver(node, "/odom", odometry(T0))
        harness.deliver(node, "/odom", odometry(T0 + 100 * MS))

        def waiting() -> list[int]:
            return [cloud_ns - T0 for (cloud_ns, _), _, _ in node.stage.waiting]

        # A set completes when the next cloud arrives; its image (150 ms on) is newer than the odometry: it waits.
        publish_set(harness, T0 + 150 * MS)
        publish_set(harness, T0 + 250 * MS)
        publish_set(harness, T0 + 350 * MS)
        assert waiting() == [160 * MS, 260 * MS] and drops == {}, (waiting(), drops)  # two may wait
        publish_set(harness, T0 + 450 * MS)
        assert waiting() == [260 * MS, 360 * MS], waiting()  # a third: the oldest is dropped
        assert drops == {"odometry_wait_overflow": 1}, drops
        assert coloured == []
        for i in range(2, 6):
            harness.deliver(node, "/odom", odometry(T0 + i * 100 * MS))
        assert harness.spin_until(lambda: len(coloured) == 2), len(coloured)
        assert [m.header.stamp for m in coloured] == [ns_to_stamp(T0 + 260 * MS), ns_to_stamp(T0 + 360 * MS)]
        assert not node.stage.waiting and drops == {"odometry_wait_overflow": 1}, drops
    finally:
        harness.close()


def test_an_odometry_jump_is_reported_by_the_colouriser_as_by_the_scan_integrator(context):
    """Its odometry.jump_* parameters were declared but unused: only the scan integrator reported jumps."""
    node = ColouriserNode(context=context, parameter_overrides=[Parameter("odometry.jump_translation", value=0.5)])
    harness = Harness(context, node)
    try:
        harness.deliver(node, "/odom", odometry(T0))
        jumped = odometry(T0 + 100 * MS)
        jumped.pose.pose = matrix_to_pose(planar_transform(ROBOT_X + 2.0, 0.0, 0.0))  # 2 m in 0.1 s
        harness.deliver(node, "/odom", jumped)
        assert len(node.history) == 2
        assert node.diagnostics.events_total.get("odometry_jump") == 1, node.diagnostics.events_total
    finally:
        harness.close()


def test_compressed_image_transport_colours_from_compressed_images_and_republishes_them_decoded(context):
    """image_transport 'compressed': CompressedImage on /camera/image_raw/compressed (as bags often hold them)."""
    from sensor_msgs.msg import CompressedImage

    from weedseg_ros.msgs.image import image_to_rgb, rgb_to_compressed_image

    node = colouriser(context, Parameter("image_transport", value="compressed"))
    harness = Harness(context, node)
    try:
        assert {s.topic_name for s in node.subscriptions} >= {"/camera/image_raw/compressed"}
        assert "/camera/image_raw" not in {s.topic_name for s in node.subscriptions}
        assert next(s for s in node.subscriptions if s.topic_name.endswith("compressed")).msg_type is CompressedImage
        coloured = harness.collect("/weedseg/coloured", PointCloud2)
        images = harness.collect("/weedseg/coloured/image", Image)
        ground_and_odometry(harness)
        pixels = image_to_rgb(image(0))
        broken = rgb_to_compressed_image(pixels, "camera_optical", T0 + 40 * MS, image_format="png")
        broken.data = broken.data[:-20]  # cut off: refused on arrival, as a raw image with short data is
        harness.deliver(node, "/camera/image_raw/compressed", broken)
        for stamp in (T0 + 50 * MS, T0 + 250 * MS):
            harness.deliver(node, "/camera/image_raw/compressed",
                            rgb_to_compressed_image(pixels, "camera_optical", stamp, image_format="png"))
            harness.deliver(node, "/camera/camera_info", model_to_camera_info(CAMERA, "camera_optical", stamp))
            harness.deliver(node, "/weedseg/integrated", cloud(stamp + 10 * MS))
        assert harness.spin_until(lambda: coloured and images)
        assert node.diagnostics.drops_total == {"malformed_image": 1}
        points = cloud_to_array(coloured[0])
        rgb = unpack_rgb(points["rgb"])
        left = points["y"] > 0
        assert np.all(rgb[left] == [255, 0, 0]) and np.all(rgb[~left] == [0, 255, 0])
        assert images[0].encoding == "rgb8" and images[0].header.stamp == coloured[0].header.stamp
        assert images[0].header.frame_id == "camera_optical"
        np.testing.assert_array_equal(image_to_rgb(images[0]), pixels)
    finally:
        harness.close()


@pytest.mark.parametrize("transport", ["raw", "compressed"])
def test_images_on_the_other_transport_are_said_with_the_setting_they_need(context, transport):
    """Configured for one transport while the camera publishes the other: the node says which setting it needs,
    instead of only camera infos that never match."""
    from sensor_msgs.msg import CompressedImage

    other = {"raw": ("/camera/image_raw/compressed", CompressedImage), "compressed": ("/camera/image_raw", Image)}
    node = ColouriserNode(context=context, parameter_overrides=[
        Parameter("image_transport", value=transport), Parameter("diagnostics.stale_after", value=0.2)])
    harness = Harness(context, node)
    try:
        harness.spin_for(0.5)
        assert "image_transport_mismatch" not in node.diagnostics.events_total  # nobody publishes either
        topic, msg_type = other[transport]
        harness.probe.create_publisher(msg_type, topic, 1)  # a camera driver on the other topic
        assert harness.spin_until(lambda: node.diagnostics.events_total.get("image_transport_mismatch", 0) >= 1)
    finally:
        harness.close()
