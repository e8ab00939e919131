"""pose_corrector node: lidar scans -> levelled cloud in base_footprint + the ground pose of base_link.

Subscribes ``/lidar/points`` (PointCloud2, ``sensor: cloud3d``) or ``/scan`` (LaserScan, ``sensor: linescan``)
and, when ``imu_mode`` is not ``none``, ``/imu`` (sensor_msgs/Imu in ``imu_frame``, mounted ``imu_to_base``).  Each scan goes
through ``core.stages.PoseStage`` (``core.ground.PoseCorrector`` + stamp order / clock-jump handling); publishes

* ``/weedseg/levelled`` (PointCloud2 in ``footprint_frame``, every input field kept, finite points only);
* ``/weedseg/ground`` (PoseStamped in ``footprint_frame``): the pose of ``base_frame`` w.r.t. the ground,
  i.e. ``T_footprint_base`` (roll, pitch, z; x = y = yaw = 0).  The colouriser composes it with odometry.

The lidar mounting is the shared ``lidar_to_base`` calibration parameter.
"""

from __future__ import annotations

import sys
from typing import Any

from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Imu, LaserScan, PointCloud2

from weedseg_ros.core.ground import GroundConfig, PoseCorrector
from weedseg_ros.core.stages.pose import PoseStage
from weedseg_ros.msgs.geometry import imu_to_rotation, matrix_to_pose
from weedseg_ros.msgs.laserscan import scan_to_cloud
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes.base import WeedsegNode, declare_config, header_stamp_ns, run_node


class PoseCorrectorNode(WeedsegNode):
    """Estimates roll/pitch/z of base_link from the ground and publishes the levelled scan."""

    def __init__(self, *, node_name: str = "pose_corrector", **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self, GroundConfig, shared={"lidar_to_base": self.frames.lidar_to_base})
        self.corrector = PoseCorrector(self.config)
        self.stage = PoseStage(self.corrector, on_drop=self.diagnostics.drop, on_warning=self.diagnostics.event)
        self.pub_levelled = self.create_publisher(PointCloud2, "weedseg/levelled", self.output_qos())
        self.pub_ground = self.create_publisher(PoseStamped, "weedseg/ground", self.output_qos())
        if self.config.sensor == "linescan":
            self.scan_topic = "scan"
            self.subscribe(LaserScan, self.scan_topic, self.on_laserscan, self.sensor_qos())
        else:
            self.scan_topic = "lidar/points"
            self.subscribe(PointCloud2, self.scan_topic, self.on_cloud, self.sensor_qos())
        if self.config.imu_mode != "none":
            self.subscribe(Imu, "imu", self.on_imu, self.state_qos())

    def on_cloud(self, msg: PointCloud2) -> None:
        """A 3-D lidar scan."""
        stamp_ns = header_stamp_ns(msg, "lidar cloud")
        self._process(cloud_to_array(msg, keep_organized=True), stamp_ns)

    def on_laserscan(self, msg: LaserScan) -> None:
        """A line-scan lidar scan."""
        stamp_ns = header_stamp_ns(msg, "laser scan")
        self._process(scan_to_cloud(msg), stamp_ns)

    def on_imu(self, msg: Imu) -> None:
        """An IMU orientation: its roll/pitch are used per ``imu_mode``."""
        self.corrector.update_imu_orientation(header_stamp_ns(msg, "IMU"), imu_to_rotation(msg), msg.header.frame_id)

    def _process(self, cloud: Any, stamp_ns: int) -> None:
        levelled, estimate = self.stage.process(cloud, stamp_ns)
        footprint = self.frames.footprint_frame
        self.publish(self.pub_levelled, array_to_cloud(levelled, footprint, stamp_ns))
        ground = PoseStamped()
        ground.header.frame_id = footprint
        ground.header.stamp = ns_to_stamp(stamp_ns)
        ground.pose = matrix_to_pose(estimate.T_footprint_base)
        self.publish(self.pub_ground, ground)


def main(args: list[str] | None = None) -> int:
    """Console script ``pose_corrector``."""
    return run_node(PoseCorrectorNode, args)


if __name__ == "__main__":
    sys.exit(main())
