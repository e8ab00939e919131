"""colouriser node: integrated cloud + camera image -> coloured cloud (rgb, u, v) and the matched image.

Inputs and outputs: ``weedseg_ros.graph`` (node ``colouriser``).  The integrated cloud (PointCloud2 in odom),
the camera image (Image; with ``image_transport: compressed`` CompressedImage JPEG/PNG on
``<image topic>/compressed``) and camera info are matched by ``core.sync.ApproximateTimePolicy`` (C++
message_filters semantics; parameters ``sync.*``) in ``core.stages.ColourisationStage``; odometry and the
ground pose (PoseStamped, the pose correction ``T_footprint_base`` from the pose corrector) place the camera.

The camera pose at the image stamp: ``T_cam_odom = inv(T_odom_base(t_img) @ T_base_cam)`` with
``T_odom_base(t_img) = T_odom_footprint(t_img) @ T_footprint_base`` -- odometry (x, y, yaw) interpolated at the
image stamp, composed with the ground correction interpolated at the image stamp (``ground_time_offset``) -- and
``T_base_cam`` the ``camera_to_base``
calibration.  A matched set whose image is newer than the odometry waits (``wait_queue_size``) for it.

Publishes the coloured cloud (PointCloud2 in odom with ``rgb``, ``u``, ``v``[, ``visible``]) and the
coloured image (the matched image, restamped with the cloud's stamp so the feature extractor
pairs them exactly; a compressed image is republished decoded, rgb8, as the extractor needs the pixels).  CameraInfo that does not describe the image's size is dropped (``camera_info_size_mismatch``).
"""

from __future__ import annotations

import sys
from typing import Any

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from weedseg_ros import graph
from weedseg_ros.core.stages.colourisation import (
    IMAGE_TRANSPORTS,
    ColouredFrame,
    ColourisationStage,
    ImageInputConfig,
    image_topic,
)
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy, require_frame
from weedseg_ros.msgs.camera_info import CameraInfoDecoder
from weedseg_ros.msgs.geometry import pose_to_matrix
from weedseg_ros.msgs.image import array_to_image, image_input
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes import ports
from weedseg_ros.nodes.node import WeedsegNode, header_stamp_ns
from weedseg_ros.nodes.run import run_node


def _decode_cloud(msg: PointCloud2) -> Any:
    return cloud_to_array(msg, keep_organized=True)


class ColouriserNode(WeedsegNode):
    """Colours the integrated cloud with the approximately synchronous camera image."""

    spec = graph.node("colouriser")

    def __init__(self, *, node_name: str = spec.name, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        configs = ports.declare_configs(self)
        self.frames, self.mount = configs["frames"], configs["mount"]
        self.wait_config, self.colouriser_config = configs["wait"], configs["colouriser"]
        self.sync_config, self.odometry_config, self.image_config = configs["sync"], configs["odometry"], configs["image"]
        image_type, check_image, decode_image = image_input(self.image_config.image_transport)
        self.stage = ColourisationStage(
            self.colouriser_config, self.sync_config, self.odometry_config, self.wait_config,
            extrinsic_from_xyzrpy(self.mount.camera_to_base),
            decode_cloud=_decode_cloud, decode_image=decode_image, decode_camera=CameraInfoDecoder(),
            check_image=check_image,
            on_drop=self.diagnostics.drop, on_warning=self.diagnostics.event, on_unmatched=self.diagnostics.unmatched,
        )
        self.pub_cloud = ports.publisher(self, "coloured")
        self.pub_image = ports.publisher(self, "coloured_image")
        ports.subscribe(self, "integrated", self.on_cloud)
        # image_transport style: the base topic is resolved (namespace, remapping) and the transport appended,
        # so remapping the image topic (-r <image>:=/front/image_color) also moves .../compressed
        base_images = self.resolve_topic_name(graph.topic("image"))
        images = image_topic(base_images, self.image_config)
        image_subscription = ports.subscribe(self, "image", self.on_image, topic=images, msg_type=image_type)
        self.image_topic = image_subscription.topic_name
        self._other_transports = {t: image_topic(base_images, ImageInputConfig(t)) for t in IMAGE_TRANSPORTS
                                  if t != self.image_config.image_transport}
        self.create_timer(self.diagnostics_config.stale_after, self._check_image_transport)
        if self.colouriser_config.rectified and "image_raw" in image_subscription.topic_name.split("/"):
            self.get_logger().warning(
                f"rectified: true projects onto the rectified image, but {image_subscription.topic_name} is the raw "
                f"one: remap it to the rectified topic (e.g. -r {graph.topic('image')}:=camera/image_rect_color)")
        ports.subscribe(self, "camera_info", self.on_camera_info)
        ports.subscribe(self, "odom", self.on_odometry)
        ports.subscribe(self, "ground", self.on_ground)

    def _check_image_transport(self) -> None:
        """No image yet, but the camera publishes on the other transport's topic: say which setting it needs
        (else the only sign is camera infos that never match)."""
        if self.diagnostics.received_total.get(self.image_topic, 0):
            return
        for transport, topic in self._other_transports.items():
            if self.count_publishers(topic):
                self.diagnostics.event("image_transport_mismatch", f"no image on {self.image_topic}, but {topic} has "
                                       f"publishers: set image_transport to {transport} (or remap the image topic)")

    @property
    def history(self) -> Any:
        """The stage's odometry history (``core.odometry.PoseHistory``)."""
        return self.stage.history

    @property
    def T_footprint_base(self) -> Any:
        """The newest ground correction received, or None before the first ground pose."""
        return self.stage.T_footprint_base

    # -- inputs ----------------------------------------------------------------------------------------
    def on_cloud(self, msg: PointCloud2) -> None:
        require_frame(msg.header.frame_id, self.frames.odom_frame, "integrated cloud")
        self._publish(self.stage.add_cloud(header_stamp_ns(msg, "integrated cloud"), msg))

    def on_image(self, msg: Any) -> None:
        self._publish(self.stage.add_image(header_stamp_ns(msg, "image"), msg))

    def on_camera_info(self, msg: CameraInfo) -> None:
        self._publish(self.stage.add_camera_info(header_stamp_ns(msg, "camera info"), msg))

    def on_odometry(self, msg: Odometry) -> None:
        self._publish(self.stage.add_odometry(*self.odometry_pose(msg)))

    def on_ground(self, msg: PoseStamped) -> None:
        require_frame(msg.header.frame_id, self.frames.footprint_frame, "ground pose")
        self.stage.add_ground(header_stamp_ns(msg, "ground pose"), pose_to_matrix(msg.pose))

    def _publish(self, frames: list[ColouredFrame]) -> None:
        for frame in frames:
            self.publish(self.pub_cloud, array_to_cloud(frame.cloud, self.frames.odom_frame, frame.stamp_ns))
            if isinstance(frame.image_item, Image):
                self.publish(self.pub_image, restamped_image(frame.image_item, frame.stamp_ns))
            else:  # compressed: the decoded pixels
                self.publish(self.pub_image, array_to_image(frame.rgb_image, "rgb8", frame.image_item.header.frame_id,
                                                            frame.stamp_ns))


def restamped_image(msg: Image, stamp_ns: int) -> Image:
    """A copy of ``msg`` (same pixels, frame and layout) stamped ``stamp_ns``."""
    out = Image(height=msg.height, width=msg.width, encoding=msg.encoding, is_bigendian=msg.is_bigendian, step=msg.step)
    out.header.frame_id = msg.header.frame_id
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.data = msg.data
    return out


def main(args: list[str] | None = None) -> int:
    """Console script ``colouriser``."""
    return run_node(ColouriserNode, args)


if __name__ == "__main__":
    sys.exit(main())
