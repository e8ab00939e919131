"""plant_mapper node: classified clouds -> fused field map, plants with stable ids, weed targets.

Inputs and outputs: ``weedseg_ros.graph`` (node ``plant_mapper``).  Subscribes the classified cloud
(PointCloud2 in ``odom_frame``: x, y, z, label, confidence, optional rgb, point_id, n_obs, visible) and feeds
every cloud to ``core.plant_map.PlantMap`` (its docstring has the rules:
evidence per voxel, point_id replacement, clustering, ids, crop protection).  Publishes, stamped with the
newest cloud's stamp, in ``odom_frame``:

* ``plants`` (PointCloud2, one point per plant, after every cloud): x, y, z (stem foot), radius,
  height, label, confidence, id, n_points, first_seen / last_seen (FLOAT64 s), treatable, distance_to_crop;
* ``weed_targets`` (geometry_msgs/PoseArray, after every cloud): the treatable weeds' stem feet;
* ``plant_markers`` (visualization_msgs/MarkerArray): a cylinder per plant in its class colour and
  its id as text (the previous set is deleted first);
* ``map`` (PointCloud2, every ``map_period`` s when it changed): voxel centres with label,
  confidence, n_obs and mean rgb.

A cloud in another frame, without label/confidence, out of order or unmappable is a counted drop.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any

import numpy as np
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from weedseg_ros import graph
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.labels import CLASS_COLOURS, CLASS_NAMES
from weedseg_ros.core.plant_map import PlantMap, plants_cloud
from weedseg_ros.core.transforms import require_frame
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.msgs.time import ns_to_stamp
from weedseg_ros.nodes import ports
from weedseg_ros.nodes.node import WeedsegNode, header_stamp_ns
from weedseg_ros.nodes.run import run_node


@dataclasses.dataclass(frozen=True)
class PlantMapperNodeConfig:
    """Parameters of the plant mapper node (the map and plants: ``PlantMapConfig``)."""

    map_period: float = param(1.0, f"period of {graph.absolute('map')} [s]", min=0.05, max=3600.0)
    publish_markers: bool = param(True, f"publish {graph.absolute('plant_markers')} for RViz")

    def __post_init__(self) -> None:
        validate(self)


def _colour(code: int) -> tuple[float, float, float]:
    rgb = CLASS_COLOURS[code]
    return ((rgb >> 16) & 0xFF) / 255.0, ((rgb >> 8) & 0xFF) / 255.0, (rgb & 0xFF) / 255.0


def plant_markers(plants: np.ndarray, frame_id: str, stamp_ns: int) -> MarkerArray:
    """DELETEALL, then per plant a cylinder (class colour, treatable weeds opaque) and a text with its id."""
    stamp = ns_to_stamp(stamp_ns)
    markers = [Marker(action=Marker.DELETEALL)]
    markers[0].header.frame_id, markers[0].header.stamp = frame_id, stamp
    for p in plants:
        label, height = int(p["label"]), max(float(p["height"]), 0.005)
        cylinder = Marker(ns="plants", id=int(p["id"]), type=Marker.CYLINDER, action=Marker.ADD)
        text = Marker(ns="plant_ids", id=int(p["id"]), type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
        for marker in (cylinder, text):
            marker.header.frame_id, marker.header.stamp = frame_id, stamp
            marker.pose.position.x, marker.pose.position.y = float(p["x"]), float(p["y"])
            marker.pose.orientation.w = 1.0
        cylinder.pose.position.z = float(p["z"]) + height / 2
        cylinder.scale.x = cylinder.scale.y = 2.0 * float(p["radius"])
        cylinder.scale.z = height
        cylinder.color.r, cylinder.color.g, cylinder.color.b = _colour(label)
        cylinder.color.a = 0.9 if p["treatable"] else 0.4
        text.pose.position.z = float(p["z"]) + height + 0.03
        text.scale.z = 0.03
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        text.text = f"{CLASS_NAMES.get(label, label)} {int(p['id'])}" + (" target" if p["treatable"] else "")
        markers += [cylinder, text]
    return MarkerArray(markers=markers)


def weed_targets(plants: np.ndarray, frame_id: str, stamp_ns: int) -> PoseArray:
    """The treatable weeds' stem feet (x, y, z; identity orientation), in ``plants`` order (by id)."""
    msg = PoseArray()
    msg.header.frame_id, msg.header.stamp = frame_id, ns_to_stamp(stamp_ns)
    for p in plants[plants["treatable"] != 0]:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = float(p["x"]), float(p["y"]), float(p["z"])
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


class PlantMapperNode(WeedsegNode):
    """Accumulates the classified clouds into the map and publishes plants, weed targets and the map."""

    spec = graph.node("plant_mapper")

    def __init__(self, *, node_name: str = spec.name, **node_kwargs: Any) -> None:
        super().__init__(node_name, **node_kwargs)
        configs = ports.declare_configs(self)
        self.frames, self.config, self.map_config = configs["frames"], configs["node"], configs["map"]
        self.plant_map = PlantMap(self.map_config, on_warning=self.diagnostics.event)
        self.pub_plants = ports.publisher(self, "plants")
        self.pub_targets = ports.publisher(self, "weed_targets")
        self.pub_markers = ports.publisher(self, "plant_markers") if self.config.publish_markers else None
        self.pub_map = ports.publisher(self, "map")
        # heavy: each classified cloud carries every point's newest label, so while busy the newest supersedes
        ports.subscribe(self, "classified", self.on_classified)
        self._map_changed = False
        self.map_timer = self.create_timer(self.config.map_period, self.publish_map)

    def on_classified(self, msg: PointCloud2) -> None:
        frame = self.frames.odom_frame
        require_frame(msg.header.frame_id, frame, "classified cloud")
        stamp_ns = header_stamp_ns(msg, "classified cloud")
        plants = self.plant_map.update(cloud_to_array(msg), stamp_ns)
        if not self.plant_map.updated:  # within update_period of the last cloud used: its points come again
            self.diagnostics.unmatched("classified_passed_over", "a classified cloud within update_period")
            return
        self._map_changed = True
        self.publish(self.pub_plants, array_to_cloud(plants_cloud(plants), frame, stamp_ns))
        self.publish(self.pub_targets, weed_targets(plants, frame, stamp_ns))
        if self.pub_markers is not None:
            self.publish(self.pub_markers, plant_markers(plants, frame, stamp_ns))

    def publish_map(self) -> None:
        """Publish the map if a cloud changed it since the last time."""
        if not self._map_changed or self.plant_map.newest_ns is None:
            return
        self._map_changed = False
        self.publish(self.pub_map, array_to_cloud(self.plant_map.voxels(), self.frames.odom_frame, self.plant_map.newest_ns))


def main(args: list[str] | None = None) -> int:
    """Console script ``plant_mapper``."""
    return run_node(PlantMapperNode, args)


if __name__ == "__main__":
    sys.exit(main())
