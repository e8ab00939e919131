"""Simulated drive -> rosbag2 recording (+ ``calibration.yaml`` and ``sim_config.json`` in the bag directory).

Topics (all stamps int ns from :class:`~weedseg_ros.sim.simulator.Simulator`):
    /lidar/points (vlp16) or /scan + /sim/scan_points (linescan)    sensor-data QoS (best effort)
    /camera/image_raw (or .../compressed)  /camera/camera_info  /sim/label_image    sensor-data QoS
    /imu (optional)                                                 sensor-data QoS
    /odom  /sim/true_pose                                           reliable
Bag receive times model the transport: a lidar sweep arrives when it is complete, a camera frame a few ms
after exposure; odometry, IMU and true pose at their stamps.  Camera frames are rendered in worker
processes (spawn) while the main process casts the lidar and writes the bag.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from weedseg_ros.bag.writer import BagWriter
from weedseg_ros.core.integrator import IntegratorConfig
from weedseg_ros.core.stages.colourisation import ImageInputConfig, image_topic
from weedseg_ros.core.transforms import rotation_from_rpy, rotation_to_quaternion
from weedseg_ros.errors import BagError, ConfigError
from weedseg_ros.graph import absolute
from weedseg_ros.sim.config import SimConfig, config_to_dict
from weedseg_ros.sim.simulator import CAMERA_FRAME, NS, Simulator

__all__ = ["simulate_recording", "RecordingSummary", "calibration_parameters", "write_calibration", "TOPICS",
           "camera_delivery"]

#: What the recording holds: the graph's inputs and the simulator's ground truth (``weedseg_ros.graph``)
TOPICS = {name: absolute(key) for name, key in (
    ("points", "lidar_points"), ("scan", "scan"), ("scan_points", "scan_points"), ("image", "image"),
    ("camera_info", "camera_info"), ("label_image", "label_image"), ("odom", "odom"), ("imu", "imu"),
    ("true_pose", "true_pose"))}
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
_CAMERA_LATENCY_NS = 5_000_000
_LIDAR_LATENCY_NS = 2_000_000


@dataclasses.dataclass
class RecordingSummary:
    """What :func:`simulate_recording` wrote."""

    out_dir: Path
    bag_dir: Path
    storage: str
    message_counts: dict[str, int]
    seconds: float
    wall_seconds: float
    calibration: Path
    sim_config: Path


#: Line scans per integrated cloud: 2 s of a 25 Hz scanner (the VLP-16 default of 10 sweeps is 1 s).
LINESCAN_INTEGRATED_SCANS = 50
#: Margin [m] around the camera's ground footprint in the VLP-16 robot's crop window.
CROP_MARGIN = 0.25


def camera_crop_window(sim: Simulator) -> dict[str, float]:
    """The scan integrator's crop window for the simulated VLP-16 robot: the camera's view of flat ground
    (its border pixels' rays met with the wheel-contact plane, base_link z = 0) plus ``CROP_MARGIN``, and behind
    it the way the robot drives while a point stays in the buffer (the manipulator's zone).  Points outside it
    are never coloured, so keeping them would cost every frame and change nothing."""
    rays = sim.camera.pixel_rays()
    border = np.concatenate([rays[0], rays[-1], rays[:, 0], rays[:, -1]])
    border = border[np.all(np.isfinite(border), axis=1)]
    directions = border @ sim.T_base_camera[:3, :3].T
    origin = sim.T_base_camera[:3, 3]
    down = directions[:, 2] < -1e-6
    ground = origin[:2] + directions[down, :2] * (-origin[2] / directions[down, 2])[:, None]
    if ground.shape[0] < 4:
        raise ConfigError("the simulated camera does not look at the ground: no crop window")
    lo, hi = ground.min(axis=0), ground.max(axis=0)
    buffer_s = IntegratorConfig().max_scans / sim.lidar_rate
    behind = sim.config.robot.speed * buffer_s
    return {"x_min": float(lo[0] - CROP_MARGIN - behind), "x_max": float(hi[0] + CROP_MARGIN),
            "y_min": float(lo[1] - CROP_MARGIN), "y_max": float(hi[1] + CROP_MARGIN)}


def calibration_parameters(sim: Simulator) -> dict[str, dict[str, Any]]:
    """The parameters a node graph needs to process the recording, by parameter-file section.

    ``/**`` (every node): the frames and the sensor mounts; ``/**/pose_corrector``: the lidar kind, the
    nominal height of base_link (the simulator's base_link lies on the wheel-contact plane) and, when the drive
    has an IMU (in base_link), ``imu_mode: replace`` (its roll/pitch, not the ground fit's); ``/**/scan_integrator``:
    for a line scanner enough scans per integrated cloud to cover the camera's view, for the VLP-16 the crop
    window of :func:`camera_crop_window`; ``/**/colouriser``: for a line scanner the clouds' lower bound of the
    approximate-time policy from the scan rate; for compressed
    images, ``/**/colouriser``: ``image_transport: compressed``.  ``/**/`` makes a
    section apply in any namespace (``__ns``), as config/weedseg.yaml does.  What the recording
    is (preset, seed, day, frames, encoding) is in ``sim_config.json``, not in parameters no node declares.
    """
    config = sim.config
    mount = config.vlp16.mount if config.sensor == "vlp16" else config.linescan.mount
    sections: dict[str, dict[str, Any]] = {
        "/**": {
            "lidar_to_base": [float(v) for v in mount],
            "camera_to_base": [float(v) for v in config.camera.mount],
            "odom_frame": ODOM_FRAME,
            "base_frame": BASE_FRAME,
        },
        "/**/pose_corrector": {
            "sensor": "cloud3d" if config.sensor == "vlp16" else "linescan",
            "nominal_height": 0.0,
        },
    }
    if config.robot.imu:
        sections["/**/pose_corrector"]["imu_mode"] = "replace"
    if config.sensor != "vlp16":
        sections["/**/scan_integrator"] = {"max_scans": LINESCAN_INTEGRATED_SCANS}
        # an integrated cloud per line scan (25-50 Hz): the colouriser's lower bound for clouds follows the rate
        sections["/**/colouriser"] = {"sync.lower_bounds": [0.5 / sim.lidar_rate, 0.01, 0.01]}
    else:
        sections["/**/scan_integrator"] = camera_crop_window(sim)
    if config.camera.compression != "none":
        sections.setdefault("/**/colouriser", {})["image_transport"] = "compressed"
    return sections


def camera_image_topic(config: Any) -> tuple[str, str]:
    """(topic, message type) of the recording's camera images: raw, or image_transport's ``/compressed``."""
    if config.camera.compression == "none":
        return TOPICS["image"], "sensor_msgs/msg/Image"
    return image_topic(TOPICS["image"], ImageInputConfig("compressed")), "sensor_msgs/msg/CompressedImage"


def _yaml_value(value: Any) -> str:
    """YAML text of a scalar or list, doubles always with a decimal point (rclpy refuses 1 for a double)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ConfigError(f"calibration value {value!r} is not finite")
        text = repr(float(value))
        return text if ("." in text or "e" in text or "inf" in text) else text + ".0"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_yaml_value(v) for v in value) + "]"
    return json.dumps(str(value))


def write_calibration(path: Path, sections: dict[str, dict[str, Any]]) -> None:
    """Write a ROS 2 parameter file with one ``ros__parameters`` block per section (``/**`` = every node)."""
    lines = ["# Calibration of a simulated recording (weedseg_ros simulate); give it after config/weedseg.yaml."]
    for section, params in sections.items():
        lines += [f"{section}:", "  ros__parameters:"]
        lines += [f"    {name}: {_yaml_value(value)}" for name, value in params.items()]
    path.write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------ messages
class _MessageFactory:
    """Builds the recording's rclpy messages from simulator samples."""

    def __init__(self, sim: Simulator) -> None:
        # ROS message modules are imported here: the pure simulation does not need them.
        from geometry_msgs.msg import PoseStamped  # noqa: PLC0415
        from nav_msgs.msg import Odometry  # noqa: PLC0415
        from sensor_msgs.msg import Imu, LaserScan  # noqa: PLC0415

        from weedseg_ros.msgs import camera_info, geometry, image, pointcloud2  # noqa: PLC0415
        from weedseg_ros.msgs import time as msg_time  # noqa: PLC0415

        self.PoseStamped, self.Odometry, self.Imu, self.LaserScan = PoseStamped, Odometry, Imu, LaserScan
        self.camera_info, self.geometry, self.image, self.pointcloud2, self.time = (
            camera_info, geometry, image, pointcloud2, msg_time)
        self.sim = sim
        self.camera = sim.camera

    def odometry(self, stamp_ns: int, x: float, y: float, yaw: float, v: float, w: float) -> Any:
        msg = self.Odometry()
        msg.header.frame_id = ODOM_FRAME
        msg.header.stamp = self.time.ns_to_stamp(stamp_ns)
        msg.child_frame_id = BASE_FRAME
        qx, qy, qz, qw = rotation_to_quaternion(rotation_from_rpy(0.0, 0.0, yaw))
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = float(x), float(y), 0.0
        msg.pose.pose.orientation.x, msg.pose.pose.orientation.y = float(qx), float(qy)
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = float(qz), float(qw)
        # z, roll, pitch are not observed by wheel odometry: huge variance.
        msg.pose.covariance = np.diag([0.01, 0.01, 1e6, 1e6, 1e6, 0.03]).reshape(-1).astype(np.float64)
        msg.twist.twist.linear.x = float(v)
        msg.twist.twist.angular.z = float(w)
        msg.twist.covariance = np.diag([0.001, 1e-4, 1e6, 1e6, 1e6, 0.001]).reshape(-1).astype(np.float64)
        return msg

    def true_pose(self, stamp_ns: int, T: np.ndarray) -> Any:
        msg = self.PoseStamped()
        msg.header.frame_id = ODOM_FRAME
        msg.header.stamp = self.time.ns_to_stamp(stamp_ns)
        msg.pose = self.geometry.matrix_to_pose(T)
        return msg

    def imu(self, stamp_ns: int, q: np.ndarray, omega: np.ndarray, accel: np.ndarray) -> Any:
        msg = self.Imu()
        msg.header.frame_id = BASE_FRAME
        msg.header.stamp = self.time.ns_to_stamp(stamp_ns)
        msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q)
        msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in omega)
        msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(v) for v in accel)
        sigma = self.sim.config.robot.imu_orientation_noise
        msg.orientation_covariance = np.diag([sigma**2, sigma**2, 0.01]).reshape(-1).astype(np.float64)
        msg.angular_velocity_covariance = np.diag([1e-5] * 3).reshape(-1).astype(np.float64)
        msg.linear_acceleration_covariance = np.diag([0.0025] * 3).reshape(-1).astype(np.float64)
        return msg

    def laser_scan(self, stamp_ns: int, scan: Any) -> Any:
        model = self.sim.lidar
        msg = self.LaserScan()
        msg.header.frame_id = self.sim.lidar_frame_id
        msg.header.stamp = self.time.ns_to_stamp(stamp_ns)
        msg.angle_min, msg.angle_max = float(model.angle_min), float(model.angle_max)
        msg.angle_increment = float(model.angle_increment)
        msg.time_increment = float(model.time_increment)
        msg.scan_time = float(model.scan_time)
        msg.range_min, msg.range_max = float(model.config.min_range), float(model.config.max_range)
        msg.ranges = scan.ranges.astype(np.float32)
        msg.intensities = scan.intensities.astype(np.float32)
        return msg

    def cloud(self, cloud: np.ndarray, frame_id: str, stamp_ns: int) -> Any:
        return self.pointcloud2.array_to_cloud(cloud, frame_id, stamp_ns)

    def camera_image(self, stamp_ns: int, rgb: np.ndarray) -> Any:
        """The camera's image message of a rendered frame: compressed, Bayer mosaic or rgb8 (the camera config)."""
        compression = self.sim.config.camera.compression
        if compression != "none":
            return self.image.rgb_to_compressed_image(rgb, CAMERA_FRAME, stamp_ns, image_format=compression)
        if self.sim.config.camera.bayer:
            return self.image.array_to_image(self.image.rgb_to_bayer(rgb, "rggb"), "bayer_rggb8", CAMERA_FRAME, stamp_ns)
        return self.image.array_to_image(rgb, "rgb8", CAMERA_FRAME, stamp_ns)

    def camera_messages(self, stamp_ns: int, rgb: np.ndarray, label: np.ndarray) -> tuple[Any, Any, Any]:
        image = self.camera_image(stamp_ns, rgb)
        info = self.camera_info.model_to_camera_info(self.camera, CAMERA_FRAME, stamp_ns)
        mask = self.image.array_to_image(label, "mono8", CAMERA_FRAME, stamp_ns)
        return image, info, mask


def camera_delivery(sim: Simulator):
    """``rgb -> rgb``: a rendered frame as the graph receives it from the recording -- the camera's message
    (:meth:`_MessageFactory.camera_image`: a Bayer mosaic, JPEG / PNG or rgb8) decoded by the colouriser's image
    transport, so a demosaiced or compressed image, not the render."""
    from weedseg_ros.msgs.image import image_input  # noqa: PLC0415

    factory = _MessageFactory(sim)
    _, _, decode = image_input("raw" if sim.config.camera.compression == "none" else "compressed")
    return lambda rgb: decode(factory.camera_image(0, rgb))[0]


# ------------------------------------------------------------------------------------------ workers
_WORKER_SIM: Simulator | None = None


def _worker_init(config: SimConfig) -> None:
    """Camera worker start-up (a fresh ``spawn`` process): one OpenCV thread, its own simulator.

    Forking the parent instead deadlocked now and then: a lock held by one of the parent's threads (OpenCV,
    BLAS, the bag writer) at fork time is never released in the child.  The simulator is deterministic from
    its config, so every worker renders exactly the frames the parent would.
    """
    global _WORKER_SIM
    import cv2  # noqa: PLC0415

    cv2.setNumThreads(1)
    _WORKER_SIM = Simulator(config)


def _render_in_worker(index: int) -> tuple[int, np.ndarray, np.ndarray]:
    """Render camera frame ``index`` with the worker's simulator."""
    if _WORKER_SIM is None:
        raise RuntimeError("camera worker started without a simulator")
    frame = _WORKER_SIM.camera_frame(index)
    return frame.stamp_ns, frame.image.rgb, frame.image.label


def _camera_stream(sim: Simulator, workers: int) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """Camera frames in order, rendered by ``workers`` spawned processes (or in-process for 0/1)."""
    if workers <= 1 or sim.camera_count < 4 or not sim.field_from_config:
        for k in range(sim.camera_count):
            frame = sim.camera_frame(k)
            yield frame.stamp_ns, frame.image.rgb, frame.image.label
        return
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(sim.config,))
    try:
        window = 2 * workers
        futures = [pool.submit(_render_in_worker, k) for k in range(min(window, sim.camera_count))]
        next_index = len(futures)
        for _ in range(sim.camera_count):
            result = futures.pop(0).result()
            if next_index < sim.camera_count:
                futures.append(pool.submit(_render_in_worker, next_index))
                next_index += 1
            yield result
    finally:
        pool.shutdown(cancel_futures=True)


# ------------------------------------------------------------------------------------------ recording
def simulate_recording(
    config: SimConfig,
    out_dir: str | Path,
    *,
    storage: str = "sqlite3",
    progress: bool = True,
    workers: int | None = None,
    simulator: Simulator | None = None,
) -> RecordingSummary:
    """Simulate ``config`` and write ``out_dir/bag`` (rosbag2), ``calibration.yaml`` and ``sim_config.json``.

    ``out_dir`` is the rosbag2 directory itself (it must not exist; the two files are put next to
    ``metadata.yaml``, where the offline runner looks for ``calibration.yaml``).  ``workers`` camera-render
    processes (default: 2 when the machine has 2+ cores, else in-process).
    """
    if not isinstance(config, SimConfig):
        raise ConfigError(f"simulate_recording needs a SimConfig, got {type(config).__name__}")
    started = time.perf_counter()
    out = Path(out_dir)
    bag_dir = out
    if bag_dir.exists():
        raise BagError(f"{bag_dir} exists already; a recording is never overwritten")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise BagError(f"cannot create {out.parent}: {err}") from err
    sim = simulator if simulator is not None else Simulator(config)
    if workers is None:
        workers = 2 if (os.cpu_count() or 1) >= 2 else 1
    factory = _MessageFactory(sim)
    vlp16 = config.sensor == "vlp16"

    odom_stamps, odom = sim.odometry()
    true_T = sim.true_poses(sim.odom_times)
    events: list[tuple[int, int, int]] = []  # (bag time, kind, index); kind order breaks ties
    lidar_latency = int(round(NS / sim.lidar_rate)) + _LIDAR_LATENCY_NS
    events += [(int(sim.stamp_ns(sim.lidar_time(k))) + lidar_latency, 0, k) for k in range(sim.lidar_count)]
    camera_stamps = sim.camera_stamp_ns(sim.camera_times)
    events += [(int(s) + _CAMERA_LATENCY_NS, 1, k) for k, s in enumerate(camera_stamps)]
    events += [(int(s), 2, k) for k, s in enumerate(odom_stamps)]
    if config.robot.imu:
        imu_stamps, imu = sim.imu()
        events += [(int(s), 3, k) for k, s in enumerate(imu_stamps)]
    events.sort()
    # The camera stream starts its workers now.
    cameras = _camera_stream(sim, workers)
    first_camera = next(cameras) if sim.camera_count else None

    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        bar = tqdm(total=sim.lidar_count + sim.camera_count, unit="frame", desc="simulate", leave=False)
    try:
        with BagWriter(bag_dir, storage=storage) as bag:
            if vlp16:
                bag.add_topic(TOPICS["points"], "sensor_msgs/msg/PointCloud2", qos="sensor")
            else:
                bag.add_topic(TOPICS["scan"], "sensor_msgs/msg/LaserScan", qos="sensor")
                bag.add_topic(TOPICS["scan_points"], "sensor_msgs/msg/PointCloud2", qos="sensor")
            image_topic, image_type = camera_image_topic(config)
            bag.add_topic(image_topic, image_type, qos="sensor")
            bag.add_topic(TOPICS["camera_info"], "sensor_msgs/msg/CameraInfo", qos="sensor")
            bag.add_topic(TOPICS["label_image"], "sensor_msgs/msg/Image", qos="sensor")
            bag.add_topic(TOPICS["odom"], "nav_msgs/msg/Odometry", qos="reliable")
            bag.add_topic(TOPICS["true_pose"], "geometry_msgs/msg/PoseStamped", qos="reliable")
            if config.robot.imu:
                bag.add_topic(TOPICS["imu"], "sensor_msgs/msg/Imu", qos="sensor")
            for bag_time, kind, k in events:
                if kind == 0:
                    frame = sim.lidar_frame(k)
                    if vlp16:
                        bag.write(TOPICS["points"], bag_time, factory.cloud(frame.cloud, sim.lidar_frame_id, frame.stamp_ns))
                    else:
                        bag.write(TOPICS["scan"], bag_time, factory.laser_scan(frame.stamp_ns, frame.scan))
                        bag.write(TOPICS["scan_points"], bag_time,
                                  factory.cloud(frame.scan.points, sim.lidar_frame_id, frame.stamp_ns))
                    if bar is not None:
                        bar.update(1)
                elif kind == 1:
                    stamp, rgb, label = first_camera if k == 0 else next(cameras)
                    image, info, mask = factory.camera_messages(stamp, rgb, label)
                    bag.write(image_topic, bag_time, image)
                    bag.write(TOPICS["camera_info"], bag_time, info)
                    bag.write(TOPICS["label_image"], bag_time, mask)
                    if bar is not None:
                        bar.update(1)
                elif kind == 2:
                    stamp = int(odom_stamps[k])
                    bag.write(TOPICS["odom"], bag_time, factory.odometry(
                        stamp, odom.x[k], odom.y[k], odom.yaw[k], odom.v[k], odom.yaw_rate[k]))
                    bag.write(TOPICS["true_pose"], bag_time, factory.true_pose(stamp, true_T[k]))
                else:
                    bag.write(TOPICS["imu"], bag_time, factory.imu(
                        int(imu_stamps[k]), imu.quaternion[k], imu.angular_velocity[k], imu.linear_acceleration[k]))
            counts = bag.message_counts
    finally:
        cameras.close()
        if bar is not None:
            bar.close()
    calibration = out / "calibration.yaml"
    write_calibration(calibration, calibration_parameters(sim))
    sim_json = out / "sim_config.json"
    sim_json.write_text(json.dumps(config_to_dict(config), indent=2, sort_keys=True) + "\n")
    return RecordingSummary(out_dir=out, bag_dir=bag_dir, storage=storage, message_counts=counts,
                            seconds=config.seconds, wall_seconds=time.perf_counter() - started,
                            calibration=calibration, sim_config=sim_json)
