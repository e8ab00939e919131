"""End to end over DDS: node processes fed by ``weedseg_ros replay`` (another process) on a simulated drive.

* the three geometry/colour nodes: the coloured cloud on the far end has every field, the odom frame and
  colours that come from the right objects (simulator label masks);
* the five nodes with a model: the classified cloud a manipulator receives (reliable) has x, y, z, rgb,
  label, confidence and the pass-through fields, and agrees with the offline runner on the same drive.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from weedseg_ros.tools.graph import NodeProcesses

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "config" / "weedseg.yaml"
INPUT_TOPICS = ("/lidar/points", "/odom", "/camera/image_raw", "/camera/camera_info")
# /odom has two subscribers in these graphs (scan integrator, colouriser): the replay waits for both.
WAIT_TOPICS = ("/lidar/points", "/odom=2", "/camera/image_raw", "/camera/camera_info")
RATE = 0.5
# Every frame processed, as the offline runner processes them: a node that skips to the newest message while
# busy (qos.newest_only, the default; tested on its own) observes the skipped frames' points in a later frame,
# so its per-point labels are right but not the runner's, point by point.
EVERY_FRAME = {"qos.newest_only": False}
#: A line scanner's integrated cloud (2 s of scans) is coloured with every camera frame, ~0.2 s of features
#: each on a loaded two-core machine: replayed slower, so the feature extractor's queue does not overflow.
LINESCAN_RATE = 0.25


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """A short simulated boxwood drive (VLP-16 + bayer camera) with ground truth."""
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording

    bag = tmp_path_factory.mktemp("e2e") / "drive"
    simulate_recording(sim_config("boxwood", "vlp16", seconds=3.0, seed=7, day=2), bag, progress=False)
    return bag


@pytest.fixture(scope="module")
def model_path(drive: Path, tmp_path_factory) -> Path:
    """An SVM trained (small, fixed grid) on the drive's features with the nodes' own feature settings."""
    from weedseg_ros.core.features import FeatureConfig
    from weedseg_ros.core.model_file import save_model
    from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files
    from weedseg_ros.tools.training import train_model

    config = GraphParameters.from_files(recording_param_files(drive)).config("feature_extractor", FeatureConfig)
    table = load_feature_table([drive], config, max_points_per_frame=600)
    model = train_model(table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0,
                        max_points=3000)
    return save_model(tmp_path_factory.mktemp("model") / "model.npz", model)


class Listener:
    """An rclpy node in the test process that keeps every message of the given topics."""

    def __init__(self, subscriptions: dict[str, tuple[type, str]]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("e2e_listener", context=self.context)
        self.messages: dict[str, list] = {topic: [] for topic in subscriptions}
        self.lock = threading.Lock()
        for topic, (msg_type, reliability) in subscriptions.items():
            qos = (QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE) if reliability == "reliable"
                   else QoSProfile(depth=500, reliability=qos_profile_sensor_data.reliability))
            self.node.create_subscription(msg_type, topic, self._keep(topic), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _keep(self, topic: str):
        def callback(msg) -> None:
            with self.lock:
                self.messages[topic].append(msg)
        return callback

    def _spin(self) -> None:
        while self.running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.messages[topic])

    def close(self) -> None:
        import rclpy

        self.running = False
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def replay(bag: Path, topics: tuple[str, ...], wait_topics: tuple[str, ...] = WAIT_TOPICS,
           rate: float = RATE) -> subprocess.CompletedProcess:
    """``weedseg_ros replay`` in its own process, waiting for the graph to subscribe first."""
    cmd = [sys.executable, "-m", "weedseg_ros.tools.replay", str(bag), "--rate", str(rate),
           "--wait-for-subscribers", "60", "--topics", *topics, "--wait-topic", *wait_topics]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ))


def wait_quiet(listener: Listener, topic: str, quiet_s: float = 6.0, limit_s: float = 120.0) -> None:
    """Wait until ``topic`` has received nothing new for ``quiet_s`` (the pipeline drained)."""
    deadline = time.monotonic() + limit_s
    last, since = -1, time.monotonic()
    while time.monotonic() < deadline and time.monotonic() - since < quiet_s:
        count = listener.count(topic)
        if count != last:
            last, since = count, time.monotonic()
        time.sleep(0.2)


def recorded_images(bag: Path) -> dict[bytes, int]:
    """The recording's camera images: pixel data -> image stamp (to tell which image coloured a cloud)."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.time import stamp_to_ns

    with BagReader(bag) as reader:
        images = (reader.decode(m) for m in reader.messages(["/camera/image_raw"]))
        return {bytes(msg.data): stamp_to_ns(msg.header.stamp) for msg in images}


def scan_count(bag: Path, topic: str = "/lidar/points") -> int:
    from weedseg_ros.bag.reader import BagReader

    with BagReader(bag) as reader:
        return sum(1 for _ in reader.messages([topic]))


def classified_clouds(nodes: NodeProcesses, drive: Path, topics: tuple[str, ...] = INPUT_TOPICS,
                      wait_topics: tuple[str, ...] = WAIT_TOPICS, rate: float = RATE) -> tuple[list, dict[str, str]]:
    """The /weedseg/classified messages of ``nodes`` fed the replayed ``drive``, and the nodes' log tails."""
    from sensor_msgs.msg import PointCloud2

    listener = Listener({"/weedseg/classified": (PointCloud2, "reliable")})
    try:
        with nodes:
            nodes.wait_ready(listener.node, timeout_s=90)
            result = replay(drive, topics, wait_topics, rate)
            assert result.returncode == 0, result.stderr
            wait_quiet(listener, "/weedseg/classified", quiet_s=10.0)
            assert not nodes.exited(), {n: nodes.log(n)[-2000:] for n in nodes.exited()}
            logs = {n: nodes.log(n)[-1500:] for n in nodes.nodes}
    finally:
        listener.close()
    return listener.messages["/weedseg/classified"], logs


def label_agreement(online: dict[int, np.ndarray], offline: dict[int, np.ndarray]) -> tuple[int, int, int]:
    """(online points, of them the same return offline, of those with the same label) over common stamps."""
    matched = same = total = 0
    for stamp in sorted(set(online) & set(offline)):
        a, b = online[stamp], offline[stamp].reshape(-1)
        ia, ib = same_returns(a, b)
        total += a.shape[0]
        matched += ia.size
        same += int(np.count_nonzero(a["label"][ia] == b["label"][ib]))
    return total, matched, same


def test_three_nodes_colour_the_replayed_drive_correctly(drive: Path):
    from sensor_msgs.msg import Image, PointCloud2

    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.tools.gt_checks import colour_agreement, label_images

    listener = Listener({
        "/weedseg/coloured": (PointCloud2, "reliable"),
        "/weedseg/coloured/image": (Image, "reliable"),
    })
    nodes = NodeProcesses(["pose_corrector", "scan_integrator", "colouriser"], [PARAMS, drive / "calibration.yaml"],
                          env={"OPENBLAS_NUM_THREADS": "1"})
    try:
        with nodes:
            nodes.wait_ready(listener.node, timeout_s=60)
            result = replay(drive, INPUT_TOPICS)
            assert result.returncode == 0, result.stderr
            wait_quiet(listener, "/weedseg/coloured")
            assert not nodes.exited(), {n: nodes.log(n)[-2000:] for n in nodes.exited()}
            logs = {n: nodes.log(n) for n in nodes.nodes}
    finally:
        listener.close()

    clouds = listener.messages["/weedseg/coloured"]
    scans = scan_count(drive)
    assert len(clouds) >= 0.8 * scans, (len(clouds), scans, logs)
    raw_by_bytes = recorded_images(drive)
    matched_image = {stamp_to_ns(m.header.stamp): raw_by_bytes.get(bytes(m.data))
                     for m in listener.messages["/weedseg/coloured/image"]}
    masks = label_images(drive)
    checked = correct = 0
    for msg in clouds:
        assert msg.header.frame_id == "odom"
        cloud = cloud_to_array(msg)
        names = set(cloud.dtype.names)
        assert {"x", "y", "z", "intensity", "ring", "time", "gt_label", "gt_instance", "age", "rgb", "u", "v"} <= names
        stamp = stamp_to_ns(msg.header.stamp)
        assert stamp in matched_image, "the coloured cloud's image was not republished with the cloud's stamp"
        image_stamp = matched_image[stamp]
        assert image_stamp is not None, "the republished image is none of the recorded camera images"
        assert abs(image_stamp - stamp) < 100_000_000  # approximate-time matched within one camera period
        n, ok = colour_agreement(cloud, masks[image_stamp])
        checked += n
        correct += ok
    assert checked > 10_000
    assert correct / checked >= 0.97, f"colour correctness {correct / checked:.4f} over {checked} points"

    # The same stages offline (no DDS) on the same drive: as correct, and the same colour for the same return.
    from weedseg_ros.tools.runner import run_recording

    offline = {r.stamp_ns: r.coloured for r in run_recording(drive, extract_features=False)}
    offline_checked = offline_correct = 0
    for frame in offline.values():
        n, ok = colour_agreement(frame.cloud, masks[frame.image_stamp_ns])
        offline_checked += n
        offline_correct += ok
    assert correct / checked >= offline_correct / offline_checked - 0.003, (correct / checked, offline_correct / offline_checked)
    online = {stamp_to_ns(m.header.stamp): np.array(cloud_to_array(m), copy=True) for m in clouds}
    common = sorted(set(online) & set(offline))
    assert len(common) >= 0.8 * len(online), (len(common), len(online))
    matched = same = total = 0
    for stamp in common:
        a, b = online[stamp], offline[stamp].cloud.reshape(-1)
        ia, ib = same_returns(a, b)
        total += a.shape[0]
        matched += ia.size
        same += int(np.count_nonzero(a["rgb"].view(np.uint32)[ia] == b["rgb"].view(np.uint32)[ib]))
    assert matched >= 0.95 * total, f"only {matched} of {total} online points were coloured offline too"
    assert same >= 0.99 * matched, f"online and offline colours agree on {same / matched:.4f} of {matched} points"


def test_a_namespaced_graph_colours_a_drive_of_compressed_images_replayed_into_its_namespace(tmp_path: Path):
    """A second robot on the same DDS domain: the three nodes under /robot1 (``__ns``), the camera's images
    JPEG-compressed (image_transport's ``compressed``, as the simulator's calibration.yaml configures the
    colouriser for), the recording replayed with ``--namespace /robot1``.  The coloured cloud arrives on
    /robot1/weedseg/coloured, coloured from the right objects and as the offline runner colours it."""
    from sensor_msgs.msg import PointCloud2

    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording
    from weedseg_ros.tools.gt_checks import colour_agreement, label_images
    from weedseg_ros.tools.runner import run_recording

    config = sim_config("boxwood", "vlp16", seconds=2.0, seed=7, day=2)
    config = dataclasses.replace(config, camera=dataclasses.replace(config.camera, compression="jpeg"))
    drive = tmp_path / "jpeg_drive"
    simulate_recording(config, drive, progress=False)
    compressed_topic = "/camera/image_raw/compressed"
    topics = ("/lidar/points", "/odom", compressed_topic, "/camera/camera_info")
    listener = Listener({"/robot1/weedseg/coloured": (PointCloud2, "reliable")})
    nodes = NodeProcesses(["pose_corrector", "scan_integrator", "colouriser"], [PARAMS, drive / "calibration.yaml"],
                          env={"OPENBLAS_NUM_THREADS": "1"}, ros_arguments=["-r", "__ns:=/robot1"])
    try:
        with nodes:
            nodes.wait_ready(listener.node, timeout_s=60)
            cmd = [sys.executable, "-m", "weedseg_ros.tools.replay", str(drive), "--rate", str(RATE), "--namespace", "/robot1",
                   "--wait-for-subscribers", "60", "--topics", *topics,
                   "--wait-topic", "/robot1/lidar/points", "/robot1/odom=2", "/robot1" + compressed_topic]
            result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ))
            assert result.returncode == 0, result.stderr
            wait_quiet(listener, "/robot1/weedseg/coloured")
            assert not nodes.exited(), {n: nodes.log(n)[-2000:] for n in nodes.exited()}
            logs = {n: nodes.log(n)[-1500:] for n in nodes.nodes}
    finally:
        listener.close()

    clouds = listener.messages["/robot1/weedseg/coloured"]
    assert len(clouds) >= 0.8 * scan_count(drive), (len(clouds), logs)
    masks = label_images(drive)
    offline = {r.stamp_ns: r.coloured for r in run_recording(drive, extract_features=False)}
    checked = correct = matched = same = total = 0
    for msg in clouds:
        cloud = np.array(cloud_to_array(msg), copy=True)
        frame = offline.get(stamp_to_ns(msg.header.stamp))
        assert frame is not None, "a coloured cloud the offline runner (same transport) did not produce"
        n, ok = colour_agreement(cloud, masks[frame.image_stamp_ns])
        checked, correct = checked + n, correct + ok
        ia, ib = same_returns(cloud, frame.cloud.reshape(-1))
        total, matched = total + cloud.shape[0], matched + ia.size
        same += int(np.count_nonzero(cloud["rgb"].view(np.uint32)[ia] == frame.cloud.reshape(-1)["rgb"].view(np.uint32)[ib]))
    assert checked > 5_000 and correct / checked >= 0.97, (checked, correct / max(checked, 1))
    assert matched >= 0.95 * total and same >= 0.99 * matched, (matched, total, same)


@pytest.mark.parametrize("one_process", [False, True], ids=["five_processes", "weedseg_all"])
def test_five_nodes_classify_the_replayed_drive_like_the_offline_runner(drive: Path, model_path: Path, one_process: bool):
    from weedseg_ros.core.model_file import load_model
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.tools.graph import ALL_IN_ONE, GRAPH_NODES
    from weedseg_ros.tools.runner import run_recording

    model = {"feature_extractor:model_path" if one_process else "model_path": str(model_path)}
    if one_process:  # the node name is part of the parameter name: one process holds all five nodes
        model["classifier:model_path"] = str(model_path)
        nodes = NodeProcesses([ALL_IN_ONE[0]], [PARAMS, drive / "calibration.yaml"], node_parameters={ALL_IN_ONE[0]: model},
                              parameters=EVERY_FRAME, env={"OPENBLAS_NUM_THREADS": "1"})
    else:
        nodes = NodeProcesses([n for n, _ in GRAPH_NODES], [PARAMS, drive / "calibration.yaml"], parameters=EVERY_FRAME,
                              node_parameters={n: model for n in ("feature_extractor", "classifier")}, env={"OPENBLAS_NUM_THREADS": "1"})
    messages, logs = classified_clouds(nodes, drive)
    online = {}
    for msg in messages:
        assert msg.header.frame_id == "odom"
        cloud = np.array(cloud_to_array(msg), copy=True)
        assert {"x", "y", "z", "rgb", "label", "confidence", "n_obs", "point_id", "gt_label", "ring", "intensity"} <= set(cloud.dtype.names)
        assert cloud["rgb"].dtype == np.float32 and cloud["label"].dtype == np.uint8
        assert not any(n.startswith("f_") for n in cloud.dtype.names)  # features are not in the manipulator's topic
        online[stamp_to_ns(msg.header.stamp)] = cloud
    scans = scan_count(drive)
    assert len(online) >= 0.7 * scans, (len(online), scans, logs)

    offline = {r.stamp_ns: r.classified for r in run_recording(drive, model=load_model(model_path))}
    common = sorted(set(online) & set(offline))
    assert len(common) >= 0.7 * len(online)
    # The same lidar return (same ring and firing time, within 1 cm: the ground estimates of online and
    # offline may differ where a message was lost on the way) must get the same label.
    total, matched, same = label_agreement(online, offline)
    assert matched >= 0.95 * total, f"only {matched} of {total} online points were classified offline too"
    assert same >= 0.99 * matched, f"online and offline labels agree on {same / matched:.4f} of {matched} points"


def same_returns(a: np.ndarray, b: np.ndarray, tolerance: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Indices of points of ``a`` and ``b`` that are the same lidar return: nearest within ``tolerance``,
    with the same ``ring`` (a line scan's beam ``angle``) and ``time`` (the lidar's own fields, carried through
    every node unchanged)."""
    from scipy.spatial import cKDTree

    xyz_a = np.column_stack([a["x"], a["y"], a["z"]]).astype(np.float64)
    xyz_b = np.column_stack([b["x"], b["y"], b["z"]]).astype(np.float64)
    distance, nearest = cKDTree(xyz_b).query(xyz_a, distance_upper_bound=tolerance)
    found = np.isfinite(distance)
    ia = np.flatnonzero(found)
    ib = nearest[found]
    beam = "ring" if "ring" in (a.dtype.names or ()) else "angle"
    keep = (a[beam][ia] == b[beam][ib]) & (a["time"][ia] == b["time"][ib])
    return ia[keep], ib[keep]


def test_five_nodes_classify_a_replayed_line_scan_drive_like_the_offline_runner(tmp_path: Path):
    """Paper 000's set-up: LaserScans of an inclined line scanner (+ IMU) into the five node processes, a
    model trained on the drive by the offline runner; the classified clouds agree with the runner's point by
    point and, scored with the simulator's per-beam ground truth, are mostly right."""
    import dataclasses

    from weedseg_ros.core.features import FeatureConfig
    from weedseg_ros.core.model_file import load_model, save_model
    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording
    from weedseg_ros.tools.graph import GRAPH_NODES
    from weedseg_ros.tools.gt_checks import ScanGroundTruth
    from weedseg_ros.tools.runner import GraphParameters, load_feature_table, recording_param_files, run_recording
    from weedseg_ros.tools.training import train_model

    config = sim_config("boxwood", "linescan", seconds=2.5, seed=7, day=2)
    config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, imu=True))
    drive = tmp_path / "linescan_drive"
    simulate_recording(config, drive, progress=False)
    features = GraphParameters.from_files(recording_param_files(drive)).config("feature_extractor", FeatureConfig)
    table = load_feature_table([drive], features, max_points_per_frame=600)
    model_path = save_model(tmp_path / "model.npz", train_model(
        table, table.gt_label, "svm", grid={"C": (10.0,), "gamma_factor": (1.0,)}, cv=0, max_points=3000))

    nodes = NodeProcesses([n for n, _ in GRAPH_NODES], [PARAMS, drive / "calibration.yaml"], parameters=EVERY_FRAME,
                          node_parameters={n: {"model_path": str(model_path)} for n in ("feature_extractor", "classifier")},
                          env={"OPENBLAS_NUM_THREADS": "1"})
    messages, logs = classified_clouds(nodes, drive, ("/scan", "/imu", "/odom", "/camera/image_raw", "/camera/camera_info"),
                                       ("/scan", "/imu", "/odom=2", "/camera/image_raw", "/camera/camera_info"), LINESCAN_RATE)
    online = {}
    for msg in messages:
        cloud = np.array(cloud_to_array(msg), copy=True)
        assert {"x", "y", "z", "rgb", "label", "confidence", "angle", "range", "time", "age"} <= set(cloud.dtype.names)
        online[stamp_to_ns(msg.header.stamp)] = cloud
    offline = {r.stamp_ns: r.classified for r in run_recording(drive, model=load_model(model_path))}
    assert len(online) >= 0.7 * len(offline) > 0, (len(online), len(offline), logs)
    total, matched, same = label_agreement(online, offline)
    truth = ScanGroundTruth.from_bag(drive)
    scored = correct = 0
    for stamp, cloud in online.items():
        gt = truth.labels_of_cloud(cloud, stamp)
        known = gt <= 2
        scored, correct = scored + int(known.sum()), correct + int(np.count_nonzero(cloud["label"][known] == gt[known]))
    assert matched >= 0.95 * total, f"only {matched} of {total} online points were classified offline too"
    assert same >= 0.99 * matched, f"online and offline labels agree on {same / matched:.4f} of {matched} points"
    points = sum(cloud.shape[0] for cloud in online.values())
    assert scored >= 0.95 * points and correct / scored > 0.9, (scored, points, correct / max(scored, 1))


def test_true_pose_oracle_runs_the_pose_stage_range_smoothing(drive: Path):
    """The benchmark's oracle (true pose, no ground fit) smooths ranges as the pose stage would, and colours
    at least as well as the estimated pose."""
    from weedseg_ros.tools.gt_checks import colour_agreement, label_images, run_with_true_pose
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files, run_recording

    masks = label_images(drive)

    def score(window: int, oracle: bool) -> tuple[int, float, str]:
        params = GraphParameters.from_files(recording_param_files(drive),
                                            {"pose_corrector": {"range_smoothing_window": window}})
        graph = OfflineGraph(params, extract_features=False)
        frames = run_with_true_pose(drive, graph) if oracle else run_recording(drive, graph=graph)
        checked = correct = 0
        for result in frames:
            n, ok = colour_agreement(result.coloured.cloud, masks[result.coloured.image_stamp_ns])
            checked, correct = checked + n, correct + ok
        return checked, correct / max(checked, 1), graph.pose.corrector.last_range_layout

    estimated, oracle, oracle_raw = score(4, False), score(4, True), score(0, True)
    assert estimated[2] == oracle[2] == "organized"  # the scans were smoothed as the node smooths them
    assert oracle[1] >= estimated[1] - 0.002 and oracle[1] > 0.98, (oracle, estimated)
    # Smoothing reached the oracle: fewer noisy points are taken for hidden, so more are coloured.
    assert oracle[0] > 1.05 * oracle_raw[0], (oracle, oracle_raw)

