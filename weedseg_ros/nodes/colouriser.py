"""colouriser node: integrated cloud + camera image -> coloured cloud (rgb, u, v) and the matched image.

Subscribes ``/weedseg/integrated`` (PointCloud2 in odom), ``/camera/image_raw`` (Image) and
``/camera/camera_info`` (CameraInfo), matched by ``core.sync.ApproximateTimePolicy`` (C++ message_filters
semantics; parameters ``sync.*``), plus ``/odom`` (Odometry) and ``/weedseg/ground`` (PoseStamped, the pose
correction ``T_footprint_base`` from the pose corrector).

The camera pose at the image stamp: ``T_cam_odom = inv(T_odom_base(t_img) @ T_base_cam)`` with
``T_odom_base(t_img) = T_odom_footprint(t_img) @ T_footprint_base`` -- odometry (x, y, yaw) interpolated at the
image stamp, composed with the latest ground correction -- and ``T_base_cam`` the ``camera_to_base``
calibration.  A matched set whose image is newer than the odometry waits (``wait_queue_size``) for it.

Publishes ``/weedseg/coloured`` (PointCloud2 in odom with ``rgb``, ``u``, ``v``[, ``visible``]) and
``/weedseg/coloured/image`` (the matched image, restamped with the cloud's stamp so the feature extractor
pairs them exactly).  CameraInfo that does not describe the image's size is dropped (``camera_info_size_mismatch``).
"""

from __future__ import annotations

import dataclasses
import sys
from collections import deque
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from weedseg_ros.core.colourise import Colouriser, ColouriserConfig
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.odometry import REASON_EMPTY, PoseHistory
from weedseg_ros.core.sync import ApproximateTimePolicy
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy, invert_transform
from weedseg_ros.errors import ConfigError, PoseUnavailableError, WeedsegError
from weedseg_ros.msgs.camera_info import camera_info_to_model
from weedseg_ros.msgs.geometry import odometry_to_matrix, pose_to_matrix
from weedseg_ros.msgs.image import image_to_rgb
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.base import (
    InputRejected,
    OdometryConfig,
    WeedsegNode,
    declare_config,
    drop_reason,
    header_stamp_ns,
    require_frame,
    run_node,
)

CLOUD, IMAGE, INFO = 0, 1, 2
_INPUT_NAMES = ("/weedseg/integrated", "/camera/image_raw", "/camera/camera_info")
_CLOCK_JUMP_NS = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class SyncConfig:
    """Approximate-time matching of cloud, image and camera info (parameters ``sync.*``)."""

    queue_size: int = param(10, "messages kept per input while looking for the best set", min=1, max=1000)
    max_interval: float = param(0.2, "largest stamp spread of a matched set [s] (0: no limit)", min=0.0, max=60.0)
    age_penalty: float = param(0.1, "penalty per second of lateness of a later candidate set", min=0.0, max=100.0)
    lower_bounds: tuple[float, ...] = param(
        (0.0, 0.0, 0.0), "least time between two messages of the cloud, image, camera info inputs [s]", min=0.0, max=60.0
    )

    def __post_init__(self) -> None:
        validate(self)
        if len(self.lower_bounds) != 3:
            raise ConfigError("SyncConfig.lower_bounds needs 3 values (cloud, image, camera info)")


@dataclasses.dataclass(frozen=True)
class ColouriserNodeConfig:
    """Parameters of the node itself."""

    wait_queue_size: int = param(5, "matched sets whose image is newer than the odometry that may wait", min=0, max=100)

    def __post_init__(self) -> None:
        validate(self)


class ColouriserNode(WeedsegNode):
    """Colours the integrated cloud with the approximately synchronous camera image."""

    def __init__(self, *, node_name: str = "colouriser", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self, ColouriserNodeConfig)
        self.colouriser_config = declare_config(self, ColouriserConfig)
        self.sync_config = declare_config(self, SyncConfig, "sync.")
        self.odometry_config = declare_config(self, OdometryConfig, "odometry.")
        self.colouriser = Colouriser(self.colouriser_config)
        self.history = PoseHistory(**self.odometry_config.history_kwargs())
        self.T_base_cam = extrinsic_from_xyzrpy(self.frames.camera_to_base)
        self.T_footprint_base: np.ndarray | None = None
        self.policy = self._new_policy()
        self.newest = [None, None, None]
        self.waiting: deque[tuple[PointCloud2, Image, CameraInfo]] = deque()
        self.pub_cloud = self.create_publisher(PointCloud2, "/weedseg/coloured", self.output_qos())
        self.pub_image = self.create_publisher(Image, "/weedseg/coloured/image", self.output_qos())
        self.create_subscription(PointCloud2, _INPUT_NAMES[CLOUD], self.guarded(_INPUT_NAMES[CLOUD], self.on_cloud), self.output_qos())
        self.create_subscription(Image, _INPUT_NAMES[IMAGE], self.guarded(_INPUT_NAMES[IMAGE], self.on_image), self.sensor_qos())
        self.create_subscription(CameraInfo, _INPUT_NAMES[INFO], self.guarded(_INPUT_NAMES[INFO], self.on_camera_info), self.sensor_qos())
        self.create_subscription(Odometry, "/odom", self.guarded("/odom", self.on_odometry), self.sensor_qos())
        self.create_subscription(PoseStamped, "/weedseg/ground", self.guarded("/weedseg/ground", self.on_ground), self.output_qos())
        for name in (*_INPUT_NAMES, "/odom", "/weedseg/ground"):
            self.diagnostics.expect_input(name)

    def _new_policy(self) -> ApproximateTimePolicy:
        cfg = self.sync_config
        return ApproximateTimePolicy(
            3,
            cfg.queue_size,
            max_interval_ns=int(round(cfg.max_interval * 1e9)) if cfg.max_interval > 0 else None,
            age_penalty=cfg.age_penalty,
            lower_bounds_ns=[int(round(b * 1e9)) for b in cfg.lower_bounds],
            on_drop=self._on_sync_drop,
        )

    def _on_sync_drop(self, index: int, stamp_ns: int, item: Any, reason: str) -> None:
        self.diagnostics.drop(f"sync_{reason}", f"{_INPUT_NAMES[index]} message {stamp_ns} not matched ({reason})")

    # -- inputs ----------------------------------------------------------------------------------------
    def on_cloud(self, msg: PointCloud2) -> None:
        require_frame(msg.header.frame_id, self.frames.odom_frame, "integrated cloud")
        self._add(CLOUD, header_stamp_ns(msg, "integrated cloud"), msg)

    def on_image(self, msg: Image) -> None:
        self._add(IMAGE, header_stamp_ns(msg, "image"), msg)

    def on_camera_info(self, msg: CameraInfo) -> None:
        self._add(INFO, header_stamp_ns(msg, "camera info"), msg)

    def on_odometry(self, msg: Odometry) -> None:
        require_frame(msg.header.frame_id, self.frames.odom_frame, "odometry")
        require_frame(msg.child_frame_id or "", self.frames.base_frame, "odometry child frame")
        header_stamp_ns(msg, "odometry")
        stamp_ns, T_odom_base = odometry_to_matrix(msg)
        if self.history.add(stamp_ns, T_odom_base).clock_jumped_back:
            self.diagnostics.event("clock_jumped_back", "odometry clock jumped back: waiting sets discarded")
            self.waiting.clear()
        self._colourise_waiting()

    def on_ground(self, msg: PoseStamped) -> None:
        require_frame(msg.header.frame_id, self.frames.footprint_frame, "ground pose")
        header_stamp_ns(msg, "ground pose")
        self.T_footprint_base = pose_to_matrix(msg.pose)

    def _add(self, index: int, stamp_ns: int, msg: Any) -> None:
        newest = self.newest[index]
        if newest is not None and newest - stamp_ns > _CLOCK_JUMP_NS:
            self.diagnostics.event("clock_jumped_back", f"{_INPUT_NAMES[index]} clock jumped back: synchroniser reset")
            self.policy.reset()
            self.newest = [None, None, None]
        self.newest[index] = stamp_ns if newest is None else max(newest, stamp_ns)
        for matched in self.policy.add(index, stamp_ns, msg):
            self.waiting.append(matched)
            while len(self.waiting) > max(self.config.wait_queue_size, 1):
                cloud, _, _ = self.waiting.popleft()
                self.diagnostics.drop("odometry_wait_overflow", f"cloud {header_stamp_ns(cloud)} waited too long for odometry")
        self._colourise_waiting()

    # -- processing ------------------------------------------------------------------------------------
    def _colourise_waiting(self) -> None:
        """Colour matched sets in order until one must wait for odometry at its image stamp."""
        while self.waiting:
            cloud_msg, image_msg, info_msg = self.waiting[0]
            try:
                self._colourise(cloud_msg, image_msg, info_msg)
            except PoseUnavailableError as err:
                if _can_wait(err) and self.config.wait_queue_size > 0:
                    return
                self.waiting.popleft()
                self.diagnostics.drop(drop_reason(err), f"cloud {header_stamp_ns(cloud_msg)}: no camera pose at the image stamp: {err}")
                continue
            except WeedsegError as err:
                self.waiting.popleft()
                self.diagnostics.drop(drop_reason(err), f"cloud {header_stamp_ns(cloud_msg)}: {err}")
                continue
            self.waiting.popleft()

    def _colourise(self, cloud_msg: PointCloud2, image_msg: Image, info_msg: CameraInfo) -> None:
        if self.T_footprint_base is None:
            raise InputRejected("no_ground_pose", "no /weedseg/ground pose yet: the camera height is unknown")
        camera = camera_info_to_model(info_msg)
        if camera.image_size != (image_msg.width, image_msg.height):
            raise InputRejected(
                "camera_info_size_mismatch",
                f"camera info describes a {camera.image_size[0]}x{camera.image_size[1]} image, "
                f"the image is {image_msg.width}x{image_msg.height}",
            )
        image_ns = header_stamp_ns(image_msg, "image")
        T_odom_base = self.history.at(image_ns) @ self.T_footprint_base
        T_cam_odom = invert_transform(T_odom_base @ self.T_base_cam)
        rgb = image_to_rgb(image_msg)
        cloud = cloud_to_array(cloud_msg, keep_organized=True)
        coloured = self.colouriser.colourise(cloud, rgb, camera, T_cam_odom)
        cloud_ns = header_stamp_ns(cloud_msg, "integrated cloud")
        self.publish(self.pub_cloud, array_to_cloud(coloured, self.frames.odom_frame, cloud_ns))
        self.publish(self.pub_image, restamped_image(image_msg, cloud_ns))


def restamped_image(msg: Image, stamp_ns: int) -> Image:
    """A copy of ``msg`` (same pixels, frame and layout) stamped ``stamp_ns``."""
    out = Image(height=msg.height, width=msg.width, encoding=msg.encoding, is_bigendian=msg.is_bigendian, step=msg.step)
    out.header.frame_id = msg.header.frame_id
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.data = msg.data
    return out


def _can_wait(err: PoseUnavailableError) -> bool:
    """Odometry may still arrive for this stamp (newer than the history, or no odometry yet)."""
    return bool(getattr(err, "retry_later", False)) or getattr(err, "reason", "") == REASON_EMPTY


def main(args: list[str] | None = None) -> int:
    """Console script ``colouriser``."""
    return run_node(ColouriserNode, args)


if __name__ == "__main__":
    sys.exit(main())
