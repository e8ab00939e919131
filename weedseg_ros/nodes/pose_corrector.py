"""pose_corrector node: lidar scans -> levelled cloud in base_footprint + the ground pose of base_link.

Inputs and outputs: ``weedseg_ros.graph`` (node ``pose_corrector``).  Subscribes the 3-D lidar cloud
(``sensor: cloud3d``) or the LaserScan (``sensor: linescan``) and, when ``imu_mode`` is not ``none``, the IMU
(sensor_msgs/Imu in ``imu_frame``, mounted ``imu_to_base``).  Each scan goes through ``core.stages.PoseStage``
(``core.ground.PoseCorrector`` + stamp order / clock-jump handling); publishes

* ``levelled`` (PointCloud2 in ``footprint_frame``, every input field kept, finite points only);
* ``ground`` (PoseStamped in ``footprint_frame``): the pose of ``base_frame`` w.r.t. the ground,
  i.e. ``T_footprint_base`` (roll, pitch, z; x = y = yaw = 0).  The colouriser composes it with odometry.

The lidar mounting is the ``lidar_to_base`` calibration parameter.
"""

from __future__ import annotations

import sys
from typing import Any

from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import Imu, LaserScan, PointCloud2

from weedseg_ros import graph
from weedseg_ros.core.ground import PoseCorrector
from weedseg_ros.core.stages.pose import PoseStage
from weedseg_ros.msgs.geometry import imu_to_rotation, matrix_to_pose
from weedseg_ros.msgs.laserscan import scan_to_cloud
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes import ports
from weedseg_ros.nodes.node import WeedsegNode, header_stamp_ns
from weedseg_ros.nodes.run import run_node


class PoseCorrectorNode(WeedsegNode):
    """Estimates roll/pitch/z of base_link from the ground and publishes the levelled scan."""

    spec = graph.node("pose_corrector")

    def __init__(self, *, node_name: str = spec.name, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        configs = ports.declare_configs(self)
        self.frames, self.config = configs["frames"], configs["ground"]
        self.corrector = PoseCorrector(self.config)
        self.stage = PoseStage(self.corrector, on_drop=self.diagnostics.drop, on_warning=self.diagnostics.event)
        self.pub_levelled = ports.publisher(self, "levelled")
        self.pub_ground = ports.publisher(self, "ground")
        if self.config.sensor == "linescan":
            ports.subscribe(self, "scan", self.on_laserscan)
        else:
            ports.subscribe(self, "lidar_points", self.on_cloud)
        if self.config.imu_mode != "none":
            ports.subscribe(self, "imu", self.on_imu)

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
