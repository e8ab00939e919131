"""Recordings of every supported lidar driver's layout run through the graph with the defaults plus calibration.

A short simulated VLP-16 drive is re-encoded, scan by scan, into the point layout of each driver as its sources
write it (docs/ENVIRONMENT "Real sensor layouts"; README "Supported lidar drivers"): velodyne_pointcloud organized
(NaN for no return) and unorganized, ouster-ros ``original`` (beams x columns), livox_ros_driver2, Hesai ROS 2.0
and nebula PointXYZIRCAEDT, each with its own per-point time field, type and unit.  Every layout must give the
coloured frames of the velodyne recording with no drop, and the same levelled points up to float precision;
the ouster one also goes through the real pose_corrector and scan_integrator nodes.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from weedseg_ros.bag.reader import BagReader
from weedseg_ros.bag.writer import BagWriter
from weedseg_ros.tools.runner import GraphParameters, OfflineGraph, recording_param_files, run_recording

CLOUD_TOPIC = "/lidar/points"


def _layout(fields: list[tuple[str, str, int]], itemsize: int) -> np.dtype:
    names, formats, offsets = zip(*fields)
    return np.dtype({"names": list(names), "formats": list(formats), "offsets": list(offsets), "itemsize": itemsize})


VELODYNE = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12), ("ring", "<u2", 16),
                    ("time", "<f4", 18)], 22)
OUSTER = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 16), ("t", "<u4", 20),
                  ("reflectivity", "<u2", 24), ("ring", "<u2", 26), ("ambient", "<u2", 28), ("range", "<u4", 32)], 48)
LIVOX = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12), ("tag", "<u1", 16),
                 ("line", "<u1", 17), ("timestamp", "<f8", 18)], 26)
HESAI = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<f4", 12), ("ring", "<u2", 16),
                 ("timestamp", "<f8", 18)], 26)
NEBULA = _layout([("x", "<f4", 0), ("y", "<f4", 4), ("z", "<f4", 8), ("intensity", "<u1", 12), ("return_type", "<u1", 13),
                  ("channel", "<u2", 14), ("azimuth", "<f4", 16), ("elevation", "<f4", 20), ("distance", "<f4", 24),
                  ("time_stamp", "<u4", 28)], 32)


def _fill(scan: np.ndarray, dtype: np.dtype) -> np.ndarray:
    out = np.zeros(scan.shape, dtype)
    for name in ("x", "y", "z"):
        out[name] = scan[name]
    return out


def _offset_ns(scan: np.ndarray) -> np.ndarray:
    return np.rint(scan["time"].astype(np.float64) * 1e9)


def velodyne_organized(scan: np.ndarray, stamp_ns: int) -> np.ndarray:
    """velodyne_pointcloud's default: organized (firings, 16 rings), NaN for no return, ``time`` f4 s relative."""
    out = _fill(scan, VELODYNE)
    out["intensity"], out["ring"], out["time"] = scan["intensity"], scan["ring"], scan["time"]
    return out


def velodyne_unorganized(scan: np.ndarray, stamp_ns: int) -> np.ndarray:
    """velodyne_pointcloud with ``organize_cloud: false``: the returns only, flat."""
    flat = velodyne_organized(scan, stamp_ns).reshape(-1)
    return flat[np.isfinite(flat["x"])]


def ouster(scan: np.ndarray, stamp_ns: int) -> np.ndarray:
    """ouster-ros ``original``: organized beams x columns (height = beams), NaN for no return, ``t`` u4 ns relative,
    ``range`` u4 mm."""
    out = _fill(scan, OUSTER)
    out["intensity"], out["ring"] = scan["intensity"], scan["ring"]
    out["t"] = _offset_ns(scan)
    distance = np.sqrt(scan["x"].astype(np.float64) ** 2 + scan["y"] ** 2 + scan["z"] ** 2)
    out["range"] = np.where(np.isfinite(distance), np.rint(distance * 1000.0), 0)
    return np.ascontiguousarray(out.T)  # (beams, columns)


def livox(scan: np.ndarray, stamp_ns: int) -> np.ndarray:
    """livox_ros_driver2 PointCloud2 (xfer_format 0): flat returns, ``timestamp`` f8 absolute ns."""
    flat = scan.reshape(-1)[np.isfinite(scan.reshape(-1)["x"])]
    out = _fill(flat, LIVOX)
    out["intensity"], out["line"] = flat["intensity"], flat["ring"]
    out["timestamp"] = stamp_ns + _offset_ns(flat)
    return out


def hesai(scan: np.ndarray, stamp_ns: int) -> np.ndarray:
    """Hesai ROS 2.0: flat (is_dense false, NaN kept), ``timestamp`` f8 absolute s."""
    flat = scan.reshape(-1)
    out = _fill(flat, HESAI)
    out["intensity"], out["ring"] = flat["intensity"], flat["ring"]
    out["timestamp"] = (stamp_ns + _offset_ns(flat)) / 1e9
    return out


def nebula(scan: np.ndarray, stamp_ns: int) -> np.ndarray:
    """nebula PointXYZIRCAEDT: flat returns, u1 intensity, ``time_stamp`` u4 ns relative to the cloud stamp."""
    flat = scan.reshape(-1)[np.isfinite(scan.reshape(-1)["x"])]
    out = _fill(flat, NEBULA)
    out["intensity"] = np.clip(np.rint(flat["intensity"]), 0, 255)
    out["channel"] = flat["ring"]
    x, y, z = (flat[n].astype(np.float64) for n in "xyz")
    out["distance"] = np.sqrt(x * x + y * y + z * z)
    out["azimuth"], out["elevation"] = np.arctan2(y, x), np.arcsin(z / out["distance"])
    out["time_stamp"] = _offset_ns(flat)
    return out


LAYOUTS: dict[str, Callable[[np.ndarray, int], np.ndarray]] = {
    "velodyne_organized": velodyne_organized, "velodyne_unorganized": velodyne_unorganized, "ouster": ouster,
    "livox": livox, "hesai": hesai, "nebula": nebula,
}
def point_keys(cloud: np.ndarray, stamp_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """What every layout keeps of a point: its ring and its time after the scan stamp [ns, float]."""
    names = cloud.dtype.names
    if "timestamp" in names:  # absolute: ns (livox) or s (hesai)
        values = cloud["timestamp"]
        offset = values - stamp_ns if values.max() > 1e15 else values * 1e9 - stamp_ns
    elif "time" in names:
        offset = cloud["time"].astype(np.float64) * 1e9
    else:
        offset = cloud["t" if "t" in names else "time_stamp"].astype(np.float64)
    ring = cloud[next(n for n in ("ring", "line", "channel") if n in names)].astype(np.int64)
    return ring, offset


def re_encode(source: Path, target: Path, layout: Callable[[np.ndarray, int], np.ndarray]) -> Path:
    """``source`` with each lidar cloud in ``layout`` (every other message as recorded), calibration kept."""
    from rclpy.serialization import serialize_message

    from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
    from weedseg_ros.msgs.time import stamp_to_ns

    with BagReader(source) as reader, BagWriter(target) as writer:
        for name, msgtype in reader.topics.items():
            writer.add_topic(name, msgtype, list(reader.offered_qos[name]) or "reliable")
        for message in reader.messages():
            raw = message.raw
            if message.topic == CLOUD_TOPIC:
                msg = reader.decode(message)
                stamp = stamp_to_ns(msg.header.stamp)
                cloud = layout(cloud_to_array(msg, keep_organized=True), stamp)
                raw = serialize_message(array_to_cloud(cloud, msg.header.frame_id, stamp))
            writer.write_raw(message.topic, message.stamp_ns, raw)
    shutil.copy(source / "calibration.yaml", target / "calibration.yaml")
    return target


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    from weedseg_ros.sim.config import sim_config
    from weedseg_ros.sim.recording import simulate_recording

    bag = tmp_path_factory.mktemp("drivers") / "drive"
    simulate_recording(sim_config("boxwood", "vlp16", seconds=1.2, seed=11, day=1), bag, progress=False)
    return bag


def run_layout(bag: Path) -> tuple[list, dict[int, np.ndarray], OfflineGraph]:
    """Coloured frames, levelled scans by stamp (by ring, then time) and the graph, defaults + calibration."""
    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(bag)), extract_features=False)
    levelled: dict[int, np.ndarray] = {}
    process = graph.pose.process

    def keep(cloud: np.ndarray, stamp_ns: int):
        out, estimate = process(cloud, stamp_ns)
        ring, offset = point_keys(out, stamp_ns)
        levelled[stamp_ns] = out[np.lexsort((offset, ring))]  # a ring's points are 55 us apart
        return out, estimate

    graph.pose.process = keep
    frames = [result.coloured for result in run_recording(bag, graph=graph)]
    return frames, levelled, graph


@pytest.fixture(scope="module")
def reference(drive: Path, tmp_path_factory):
    return run_layout(re_encode(drive, tmp_path_factory.mktemp("velodyne") / "bag", velodyne_organized))


@pytest.mark.parametrize("name", [n for n in LAYOUTS if n != "velodyne_organized"])
def test_every_driver_layout_colours_the_drive_as_the_velodyne_one(name: str, drive: Path, reference, tmp_path: Path):
    expected_frames, expected_levelled, expected_graph = reference
    assert len(expected_frames) >= 5 and expected_graph.drops == {}
    assert not any(w.startswith("no_point_time") for w in expected_graph.warnings)
    frames, levelled, graph = run_layout(re_encode(drive, tmp_path / name, LAYOUTS[name]))
    assert graph.drops == {}, graph.drops
    assert [w for w in graph.warnings if not w.startswith("odometry_")] == \
        [w for w in expected_graph.warnings if not w.startswith("odometry_")]
    assert sorted(levelled) == sorted(expected_levelled)
    # The same points in the same order fit the same ground: levelled equal to float32 ulps.  Ouster's beams x
    # columns order makes the RANSAC draw other samples: the refined plane differs within the fit's own noise
    # (up to 0.34 mm at the far points of this drive), not by a decoding error.
    atol = 1e-3 if name == "ouster" else 2e-6
    for stamp, scan in levelled.items():
        want = expected_levelled[stamp]
        assert scan.size == want.size
        (ring, offset), (want_ring, want_offset) = point_keys(scan, stamp), point_keys(want, stamp)
        np.testing.assert_array_equal(ring, want_ring)
        np.testing.assert_allclose(offset, want_offset, rtol=0, atol=500)  # float64 absolute stamps: ~256 ns
        for axis in "xyz":
            np.testing.assert_allclose(scan[axis], want[axis], rtol=3e-7, atol=atol, err_msg=f"{name} {stamp} {axis}")
    assert [f.stamp_ns for f in frames] == [f.stamp_ns for f in expected_frames]
    for frame, want in zip(frames, expected_frames):  # ouster: a point on the crop window's edge may move across
        assert abs(frame.cloud.size - want.cloud.size) <= (0.001 * want.cloud.size if name == "ouster" else 0)
        visible = np.count_nonzero(frame.cloud["visible"]) if "visible" in frame.cloud.dtype.names else frame.cloud.size
        wanted = np.count_nonzero(want.cloud["visible"]) if "visible" in want.cloud.dtype.names else want.cloud.size
        assert visible > 0 and abs(visible - wanted) <= (0.001 * wanted if name == "ouster" else 0), (name, visible, wanted)


def test_an_ouster_recording_through_the_real_nodes_integrates_as_offline(drive: Path, tmp_path: Path, context):
    """The ouster layout (``t`` UINT32 ns, organized beams x columns) into the pose_corrector and scan_integrator
    nodes with the defaults plus calibration: every scan integrated, no drop, the offline runner's clouds."""
    from nav_msgs.msg import Odometry
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import PointCloud2
    from test_node_harness import Harness

    from weedseg_ros.msgs.pointcloud2 import cloud_to_array
    from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode
    from weedseg_ros.nodes.scan_integrator import ScanIntegratorNode

    bag = re_encode(drive, tmp_path / "ouster", ouster)
    graph = OfflineGraph(GraphParameters.from_files(recording_param_files(bag)), extract_features=False)
    offline: list[tuple[int, np.ndarray]] = []
    def recorded(method):
        def call(*args):
            ready = method(*args)
            offline.extend(ready)
            return ready
        return call

    for name in ("add_scan", "add_odometry"):
        setattr(graph.integration, name, recorded(getattr(graph.integration, name)))
    list(run_recording(bag, graph=graph))
    assert len(offline) >= 10 and graph.drops == {}

    params = GraphParameters.from_files(recording_param_files(bag))
    lidar_to_base = params.node("pose_corrector")["lidar_to_base"]
    pose = PoseCorrectorNode(context=context, parameter_overrides=[Parameter("lidar_to_base", value=list(lidar_to_base))])
    window = {name: params.node("scan_integrator")[name] for name in ("x_min", "x_max", "y_min", "y_max")}
    integrator = ScanIntegratorNode(context=context, parameter_overrides=[Parameter(n, value=v) for n, v in window.items()])
    harness = Harness(context, pose, integrator)
    try:
        integrated = harness.collect("/weedseg/integrated", PointCloud2)
        with BagReader(bag) as reader:
            for message in reader.messages([CLOUD_TOPIC, "/odom"]):
                node = pose if message.topic == CLOUD_TOPIC else integrator
                harness.deliver(node, message.topic, reader.decode(message))
        assert harness.spin_until(lambda: len(integrated) >= len(offline)), (len(integrated), len(offline))
        assert pose.diagnostics.drops_total == {} and integrator.diagnostics.drops_total == {}
        assert not any(reason.startswith(("no_point_time", "point_time")) for reason in integrator.diagnostics.events_total)
        for msg, (stamp, cloud) in zip(integrated, offline):
            out = cloud_to_array(msg)
            assert out.size == cloud.size and "t" in out.dtype.names
            for axis in ("x", "y", "z", "age"):
                np.testing.assert_array_equal(out[axis], cloud[axis], err_msg=f"{stamp} {axis}")
    finally:
        harness.close()
