"""scan_integrator node: levelled scans + odometry -> integrated cloud in the odom frame.

Inputs and outputs: ``weedseg_ros.graph`` (node ``scan_integrator``).  Takes the levelled scans (PointCloud2
in base_footprint) and odometry, places each scan in odom with the odometry pose interpolated at the scan's
own stamp and integrates it (``core.stages.IntegrationStage`` over ``PoseHistory`` and ``ScanIntegrator``);
publishes the integrated cloud (PointCloud2, odom).

A scan newer than the newest odometry waits in a bounded queue (``wait_queue_size``, at most
``max_wait`` seconds of stamp time behind the newest scan) until odometry catches up; it is then placed, or
dropped with its reason (``pose_older_than_history``, ``pose_gap``, ``odometry_wait_overflow``,
``odometry_wait_timeout``...) -- a scan is never placed with a pose of another time.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from weedseg_ros import graph
from weedseg_ros.core.stages.integration import IntegrationStage
from weedseg_ros.core.transforms import require_frame
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.nodes import ports
from weedseg_ros.nodes.node import WeedsegNode, header_stamp_ns
from weedseg_ros.nodes.run import run_node


class ScanIntegratorNode(WeedsegNode):
    """Places levelled scans in odom at their own stamps and publishes the integrated cloud."""

    spec = graph.node("scan_integrator")

    def __init__(self, *, node_name: str = spec.name, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        configs = ports.declare_configs(self)
        self.frames, self.wait_config, self.integrator_config = configs["frames"], configs["wait"], configs["integrator"]
        self.odometry_config = configs["odometry"]
        self.stage = IntegrationStage(
            self.integrator_config, self.odometry_config, self.wait_config,
            on_drop=self.diagnostics.drop, on_warning=self.diagnostics.event,
        )
        self.pub_integrated = ports.publisher(self, "integrated")
        ports.subscribe(self, "levelled", self.on_scan)
        ports.subscribe(self, "odom", self.on_odometry)

    @property
    def history(self) -> Any:
        """The stage's odometry history (``core.odometry.PoseHistory``)."""
        return self.stage.history

    @property
    def waiting(self) -> Any:
        """Scans waiting for odometry, oldest first."""
        return self.stage.waiting

    def on_odometry(self, msg: Odometry) -> None:
        """Add an odometry pose, then publish the scans that were waiting for it."""
        stamp_ns, T_odom_base = self.odometry_pose(msg)
        self._publish(self.stage.add_odometry(stamp_ns, T_odom_base))

    def on_scan(self, msg: PointCloud2) -> None:
        """Place a scan now, or queue it until odometry reaches its stamp."""
        require_frame(msg.header.frame_id, self.frames.footprint_frame, "levelled scan")
        stamp_ns = header_stamp_ns(msg, "levelled scan")
        self._publish(self.stage.add_scan(stamp_ns, np.array(cloud_to_array(msg), copy=True)))

    def _publish(self, ready: list[tuple[int, np.ndarray]]) -> None:
        for stamp_ns, integrated in ready:
            self.publish(self.pub_integrated, array_to_cloud(integrated, self.frames.odom_frame, stamp_ns))


def main(args: list[str] | None = None) -> int:
    """Console script ``scan_integrator``."""
    return run_node(ScanIntegratorNode, args)


if __name__ == "__main__":
    sys.exit(main())
