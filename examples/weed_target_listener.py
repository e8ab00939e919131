"""Print the treatable weed targets nearest the tool: a minimal controller-side subscriber.

    python examples/weed_target_listener.py [--tool-x 0.9] [--tool-y 0.0] [--count 3]
        [--ros-args -r __ns:=/robot1]

Subscribes ``weedseg/plants`` (PointCloud2 in odom, one point per plant; fields in README "For the
manipulator controller's author") and ``odom`` (nav_msgs/Odometry: where the robot, hence the tool, is).
The tool's position is given in base_link (``--tool-x/--tool-y``); every plants message prints the
``--count`` treatable weeds nearest to it with their ids and distances.  Needs rclpy, numpy and the
weedseg_ros package (for the graph's topic names, ``weedseg_ros.graph``).
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import rclpy
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import PointCloud2

from weedseg_ros.graph import topic

_NUMPY = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 8: "<f8"}


def plants_array(msg: PointCloud2) -> np.ndarray:
    """The plants cloud as a structured array (little-endian, dense, as the plant mapper publishes it)."""
    dtype = np.dtype({"names": [f.name for f in msg.fields], "formats": [_NUMPY[f.datatype] for f in msg.fields],
                      "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
    return np.frombuffer(bytes(msg.data), dtype, count=msg.width * msg.height)


class WeedTargetListener(Node):
    def __init__(self, tool_xy: tuple[float, float], count: int) -> None:
        super().__init__("weed_target_listener")
        self.tool_xy, self.count = tool_xy, count
        self.pose: tuple[float, float, float] | None = None  # x, y, yaw of base_link in odom
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Odometry, topic("odom"), self.on_odom, QoSProfile(depth=50))
        self.create_subscription(PointCloud2, topic("plants"), self.on_plants, reliable)

    def on_odom(self, msg: Odometry) -> None:
        q = msg.pose.pose.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        self.pose = (msg.pose.pose.position.x, msg.pose.pose.position.y, yaw)

    def on_plants(self, msg: PointCloud2) -> None:
        if self.pose is None:
            return
        plants = plants_array(msg)
        targets = plants[plants["treatable"] != 0]
        x, y, yaw = self.pose
        tx = x + math.cos(yaw) * self.tool_xy[0] - math.sin(yaw) * self.tool_xy[1]
        ty = y + math.sin(yaw) * self.tool_xy[0] + math.cos(yaw) * self.tool_xy[1]
        distance = np.hypot(targets["x"] - tx, targets["y"] - ty)
        order = np.argsort(distance)[: self.count]
        lines = [f"weed {int(targets['id'][k])}: ({targets['x'][k]:.3f}, {targets['y'][k]:.3f}) m in odom, "
                 f"{distance[k]:.3f} m from the tool, radius {targets['radius'][k]:.3f} m, "
                 f"{targets['distance_to_crop'][k]:.3f} m from the nearest crop" for k in order]
        self.get_logger().info(f"{targets.size} targets of {plants.size} plants" + "".join(f"\n  {t}" for t in lines))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tool-x", type=float, default=0.9, help="tool position in base_link, x [m]")
    parser.add_argument("--tool-y", type=float, default=0.0, help="tool position in base_link, y [m]")
    parser.add_argument("--count", type=int, default=3, help="targets to print")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = WeedTargetListener((args.tool_x, args.tool_y), args.count)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
