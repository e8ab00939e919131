"""The graph inputs a drive may hold, in one table (:data:`INPUTS`): each by its graph description key and
transport (VLP-16 or line scan, raw or compressed images, with or without an IMU), with the mutations the fuzz
check makes of its messages and the check the node taking it makes at its door.  The topic lists, what the
replay waits for and each node's inputs follow from the table and the graph description."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from weedseg_ros.graph import TOPICS, absolute, input_subscribers, publishers, subscribers
from weedseg_ros.tools.graph import GRAPH_NODES

#: One change to a message in place (``rng`` draws its values).
Mutation = Callable[[Any, np.random.Generator], None]


# -- mutations ------------------------------------------------------------------------------------------------
_HUGE = (0, 1, 3, 7, 2**16, 2**31 - 1, 2**32 - 1)


def _zero_stamp(msg: Any, rng: np.random.Generator) -> None:
    msg.header.stamp.sec = int(rng.choice([0, -1, -(2**31)]))
    msg.header.stamp.nanosec = 0


def _cut_data(msg: Any, rng: np.random.Generator) -> None:
    data = bytes(msg.data)
    msg.data = data[: int(rng.integers(0, max(len(data), 1)))] if rng.random() < 0.7 else data + bytes(int(rng.integers(1, 999)))


def _cloud_mutations() -> list[Mutation]:
    from sensor_msgs.msg import PointField

    def dims(msg, rng):
        setattr(msg, str(rng.choice(["height", "width", "point_step", "row_step"])), int(rng.choice(_HUGE)))

    def field_type(msg, rng):
        field = msg.fields[int(rng.integers(0, len(msg.fields)))]
        field.datatype = int(rng.choice([0, 9, 200, 255]))

    def field_place(msg, rng):
        field = msg.fields[int(rng.integers(0, len(msg.fields)))]
        if rng.random() < 0.5:
            field.offset = int(rng.choice(_HUGE))
        else:
            field.count = int(rng.choice([0, 2**16, 2**31]))

    def no_z(msg, rng):
        msg.fields = [f for f in msg.fields if f.name != "z"]

    def duplicate(msg, rng):
        msg.fields = list(msg.fields) + [PointField(name="x", offset=0, datatype=8, count=1)]

    return [dims, field_type, field_place, no_z, duplicate, _cut_data, _zero_stamp]


def _image_mutations() -> list[Mutation]:
    def dims(msg, rng):
        setattr(msg, str(rng.choice(["height", "width", "step"])), int(rng.choice(_HUGE)))

    def encoding(msg, rng):
        msg.encoding = str(rng.choice(["", "rgb9", "bayer_xyz8", "32FC9", "yuv422", "16UC3", "jpeg"]))

    return [dims, encoding, _cut_data, _zero_stamp]


def _camera_info_mutations() -> list[Mutation]:
    def k(msg, rng):
        values = list(msg.k)
        values[int(rng.choice([0, 2, 4, 5, 8]))] = float(rng.choice([np.nan, np.inf, -np.inf, 0.0, -1.0]))
        msg.k = values

    def distortion(msg, rng):
        if rng.random() < 0.5:
            msg.distortion_model = str(rng.choice(["", "fisheye9", "plumb_bobby"]))
        else:
            msg.d = [float(v) for v in rng.choice([np.nan, np.inf, 1e308], size=int(rng.integers(1, 15)))]

    def size(msg, rng):
        setattr(msg, str(rng.choice(["height", "width"])), int(rng.choice([0, 2**31 - 1, 2**32 - 1])))

    def p(msg, rng):
        values = list(msg.p)
        values[int(rng.integers(0, 12))] = float(rng.choice([np.nan, np.inf]))
        msg.p = values

    return [k, distortion, size, p, _zero_stamp]


def _odometry_mutations() -> list[Mutation]:
    def quaternion(msg, rng):
        q = msg.pose.pose.orientation
        setattr(q, str(rng.choice(["x", "y", "z", "w"])), float(rng.choice([np.nan, np.inf, 1e300])))
        if rng.random() < 0.5:
            q.x = q.y = q.z = q.w = 0.0

    def position(msg, rng):
        setattr(msg.pose.pose.position, str(rng.choice(["x", "y", "z"])), float(rng.choice([np.nan, np.inf, -np.inf])))

    def frames(msg, rng):
        if rng.random() < 0.5:
            msg.header.frame_id = str(rng.choice(["", "map", "/odom", "odom ", "base_link"]))  # not a topic: frames
        else:
            msg.child_frame_id = str(rng.choice(["", "base_footprint", "odom", "/base_link"]))

    return [quaternion, position, frames, _zero_stamp]


def _laserscan_mutations() -> list[Mutation]:
    def angles(msg, rng):
        setattr(msg, str(rng.choice(["angle_min", "angle_max", "angle_increment"])),
                float(rng.choice([np.nan, np.inf, 0.0, 1e9, -1e9])))

    def ranges(msg, rng):
        values = list(msg.ranges)
        msg.ranges = values[: int(rng.integers(0, max(len(values) - 1, 1)))] if rng.random() < 0.7 else values * 2

    def limits(msg, rng):
        if rng.random() < 0.5:
            msg.range_min, msg.range_max = msg.range_max + 1.0, msg.range_min
        else:
            setattr(msg, str(rng.choice(["range_min", "range_max", "time_increment"])), float(rng.choice([np.nan, -1.0, np.inf])))

    def intensities(msg, rng):
        msg.intensities = [1.0] * int(rng.choice([1, 3, len(msg.ranges) + 5]))

    return [angles, ranges, limits, intensities, _zero_stamp]


def _imu_mutations() -> list[Mutation]:
    def orientation(msg, rng):
        q = msg.orientation
        setattr(q, str(rng.choice(["x", "y", "z", "w"])), float(rng.choice([np.nan, np.inf, 1e300])))
        if rng.random() < 0.5:
            q.x = q.y = q.z = q.w = 0.0

    def no_orientation(msg, rng):
        covariance = list(msg.orientation_covariance)
        covariance[0] = -1.0
        msg.orientation_covariance = covariance

    def frame(msg, rng):
        msg.header.frame_id = str(rng.choice(["", "imu_link", "/base_link", "odom"]))  # not a topic: frames

    return [orientation, no_orientation, frame, _zero_stamp]


def _compressed_image_mutations() -> list[Mutation]:
    def image_format(msg, rng):
        msg.format = str(rng.choice(["", "bmp", "rgb8; tiff compressed bgr8", "32FC1; compressedDepth png", "jpeg2000"]))

    def garbage(msg, rng):
        msg.data = rng.integers(0, 256, int(rng.integers(0, 4096)), dtype=np.uint8).tobytes()

    def cut(msg, rng):
        data = bytes(msg.data)
        msg.data = data[: int(rng.integers(0, max(len(data) // 4, 1)))]

    return [image_format, garbage, cut, _zero_stamp]




# -- the checks at the nodes' doors (the converters and checks they call) ------------------------------------------
def _cloud_door() -> Callable[[Any], object]:
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array

    return lambda msg: cloud_to_array(msg, keep_organized=True)


def _scan_door() -> Callable[[Any], object]:
    from weedseg_ros.msgs.laserscan import scan_to_cloud

    return scan_to_cloud


def _imu_door() -> Callable[[Any], object]:
    from weedseg_ros.core.transforms import require_frame
    from weedseg_ros.msgs.geometry import imu_to_rotation

    def imu(msg):
        require_frame(msg.header.frame_id, "base_link", "IMU (imu_frame)")
        return imu_to_rotation(msg)

    return imu


def _odometry_door() -> Callable[[Any], object]:
    from weedseg_ros.core.transforms import require_frame
    from weedseg_ros.msgs.geometry import odometry_to_matrix

    def odometry(msg):
        require_frame(msg.header.frame_id, "odom", "odometry")
        require_frame(msg.child_frame_id or "", "base_link", "odometry child frame")
        return odometry_to_matrix(msg)

    return odometry


def _image_door(transport: str) -> Callable[[], Callable[[Any], object]]:
    def door() -> Callable[[Any], object]:
        from weedseg_ros.msgs.image import image_input

        _, check, decode = image_input(transport)
        return lambda msg: (check(msg), decode(msg))

    return door


def _camera_info_door() -> Callable[[Any], object]:
    from weedseg_ros.msgs.camera_info import camera_info_to_model

    return camera_info_to_model


# -- the table ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GraphInput:
    """A graph input: its graph description ``key`` and ``transport``, ``mutations()`` (the fuzz's changes to
    its messages) and ``door()`` (a function that raises for a message the node taking it refuses)."""

    key: str
    transport: str
    mutations: Callable[[], list[Mutation]]
    door: Callable[[], Callable[[Any], object]]

    @property
    def topic(self) -> str:
        return absolute(self.key, transport=self.transport)


#: The graph inputs a drive may hold (a replay sends those the bag has), in the order the fuzz takes them.
INPUTS = (
    GraphInput("lidar_points", "raw", _cloud_mutations, _cloud_door),
    GraphInput("scan", "raw", _laserscan_mutations, _scan_door),
    GraphInput("imu", "raw", _imu_mutations, _imu_door),
    GraphInput("image", "raw", _image_mutations, _image_door("raw")),
    GraphInput("image", "compressed", _compressed_image_mutations, _image_door("compressed")),
    GraphInput("camera_info", "raw", _camera_info_mutations, _camera_info_door),
    GraphInput("odom", "raw", _odometry_mutations, _odometry_door),
)
INPUT_TOPICS = tuple(graph_input.topic for graph_input in INPUTS)
#: What a replay of each input waits for: the nodes subscribing it.
WAIT_TOPICS = {graph_input.topic: input_subscribers()[absolute(graph_input.key)] for graph_input in INPUTS}
#: The drive's inputs each node subscribes.
GRAPH_INPUT_OF = {name: tuple(i.topic for i in INPUTS if name in subscribers(i.key))
                  for name, _ in GRAPH_NODES if any(name in subscribers(i.key) for i in INPUTS)}
#: The topics the graph's nodes publish.
NODE_OUTPUTS = frozenset(absolute(key) for key in TOPICS if publishers(key))


def refused_at_the_door(graph_input: GraphInput) -> Callable[[Any], bool]:
    """Whether the node taking ``graph_input`` refuses a message at its door (its stamp, then its decoding)."""
    from weedseg_ros.errors import WeedsegError
    from weedseg_ros.nodes.node import header_stamp_ns

    door = graph_input.door()

    def refused(msg) -> bool:
        try:
            header_stamp_ns(msg)
            door(msg)
        except (WeedsegError, ValueError, OverflowError):
            return True
        return False

    return refused
