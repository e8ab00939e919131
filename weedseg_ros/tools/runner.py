"""The offline runner: the node graph's stages driven over a recording in timestamp order, without DDS.

Every node of the graph is a thin shell over a stage (``weedseg_ros.graph.NODES``: its stage, its configs
and their prefixes, its topics); this runner builds the same stages in the same order from the same configs
of the same parameter files (``config/weedseg.yaml`` sections + a recording's ``calibration.yaml``) and
feeds them the recorded messages of the graph's inputs in the order they were logged.  So a model trained on
the runner's features sees exactly what the feature extractor node computes, and the runner's classified
clouds equal the classifier node's (a test checks).

``weedseg_ros run-offline BAG [--model M]`` prints per-frame counts and, with ground truth, the accuracy.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import re
import sys
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from weedseg_ros import graph as description
from weedseg_ros.core.cloud import visible_mask
from weedseg_ros.core.config import config_from_mapping
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_from_dict, features_from_cloud
from weedseg_ros.core.ground import PoseCorrector
from weedseg_ros.core.labels import NO_LABEL
from weedseg_ros.core.model_file import TrainedModel, check_features, load_model
from weedseg_ros.core.plant_map import PlantMap
from weedseg_ros.core.stages.classification import ClassificationStage
from weedseg_ros.core.stages.colourisation import (
    IMAGE_TRANSPORTS,
    ColouredFrame,
    ColourisationStage,
    ImageInputConfig,
    image_topic,
)
from weedseg_ros.core.stages.features import FeatureStage
from weedseg_ros.core.stages.integration import IntegrationStage
from weedseg_ros.core.stages.pose import PoseStage
from weedseg_ros.core.transforms import extrinsic_from_xyzrpy
from weedseg_ros.dds import config_file
from weedseg_ros.errors import BagError, ConfigError, WeedsegError
from weedseg_ros.tools.cli import CALIBRATION_FILE, add_params_argument, in_namespace, parse_remaps
from weedseg_ros.params import ParameterFiles, section_matches_node

__all__ = [
    "DEFAULT_PARAMS",
    "NODE_NAMES",
    "GraphParameters",
    "FrameResult",
    "OfflineGraph",
    "run_recording",
    "recording_param_files",
    "param_files_for",
    "load_feature_table",
    "add_arguments",
    "run",
    "main",
]

NODE_NAMES = description.NODE_NAMES
#: The package's parameter file: the source tree's ``config/weedseg.yaml``, or the installed one (colcon).
DEFAULT_PARAMS = config_file("weedseg.yaml")


# -- parameters --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GraphParameters:
    """Flat parameters per node, merged from ROS 2 parameter files as rcl merges them."""

    per_node: Mapping[str, Mapping[str, Any]]
    sources: tuple[str, ...] = ()
    namespace: str = "/"  # the nodes' namespace: their topics and the sections that apply

    @classmethod
    def from_files(cls, files: Sequence[str | Path], overrides: Mapping[str, Mapping[str, Any]] | None = None, *,
                   namespace: str = "/") -> GraphParameters:
        """Read parameter files for the graph's nodes in ``namespace``, then ``overrides``: the values the nodes
        get from rcl (:mod:`weedseg_ros.params`: slots in first-appearance order, sticky types, rcl's
        scalar typing; files rcl would refuse raise :class:`ConfigError`)."""
        fqns = {name: in_namespace("/" + name, namespace) for name in NODE_NAMES}
        slots = ParameterFiles.read(files).slots(nodes=fqns.values())
        per_node: dict[str, dict[str, Any]] = {name: {} for name in NODE_NAMES}
        for section, values in slots.items():
            for name, fqn in fqns.items():
                if section_matches_node(section, fqn):
                    per_node[name].update(values)
        for name, values in (overrides or {}).items():
            per_node.setdefault(name, {}).update(values)
        return cls(per_node, tuple(str(f) for f in files), namespace)

    def node(self, name: str) -> Mapping[str, Any]:
        return self.per_node.get(name, {})

    def config(self, node: str, config_class: type, prefix: str = "") -> Any:
        """``config_class`` from ``node``'s parameters, exactly as the node declares it."""
        return config_from_mapping(config_class, self.node(node), prefix,
                                   where=f"node {node}, files {', '.join(self.sources) or '(defaults)'}")

    def node_config(self, node: str, key: str) -> Any:
        """The config ``key`` of ``node``'s graph description (its class and prefix), as the node declares it."""
        use = description.node(node).config(key)
        return self.config(node, description.resolve(use.cls), use.prefix)


def recording_param_files(bag_dir: str | Path, base: str | Path | None = DEFAULT_PARAMS) -> list[Path]:
    """The graph's parameter file followed by the recording's own ``calibration.yaml`` (if any)."""
    files = [Path(base)] if base is not None and Path(base).is_file() else []
    calibration = Path(bag_dir) / CALIBRATION_FILE
    if calibration.is_file():
        files.append(calibration)
    return files


def param_files_for(bag_dir: str | Path, params: Sequence[str | Path] | None) -> list[Path]:
    """``params`` (``--params``) if given, else :func:`recording_param_files`, warning on stderr when the
    recording has no calibration: the extrinsics would then be the defaults (zeros) and nothing lands in the
    camera image."""
    if params is not None:
        return [Path(p) for p in params]
    files = recording_param_files(bag_dir)
    if Path(bag_dir) / CALIBRATION_FILE not in files:
        print(f"warning: {bag_dir} has no {CALIBRATION_FILE} and no --params were given: lidar_to_base and "
              "camera_to_base are the defaults (zeros); give --params my_robot.yaml (your robot's parameter file)",
              file=sys.stderr)
    return files


# -- the graph -------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FrameResult:
    """One processed integrated cloud: coloured (the whole buffer), the features of the points its image
    observed and (given a model) the classified buffer."""

    stamp_ns: int
    coloured: ColouredFrame
    features: np.ndarray | None
    classified: np.ndarray | None
    ground_rpy_z: tuple[float, float, float]
    plants: np.ndarray | None = None  # the plant mapper's plants after this frame (core.plant_map.PLANT_DTYPE)


class OfflineGraph:
    """The six nodes' stages wired as the topics wire the nodes, fed decoded messages one at a time."""

    def __init__(self, params: GraphParameters, *, model: TrainedModel | None = None,
                 feature_config: FeatureConfig | None = None, colour_reference: np.ndarray | None = None,
                 extract_features: bool = True, frame_stride: int = 1) -> None:
        from weedseg_ros.msgs.camera_info import CameraInfoDecoder
        from weedseg_ros.msgs.image import image_input

        self.drops: dict[str, int] = {}
        self.unmatched: dict[str, int] = {}  # inputs left unused by design (see core.stages)
        self.warnings: list[str] = []
        self.frames = params.node_config("pose_corrector", "frames")
        ground = params.node_config("pose_corrector", "ground")
        self.sensor = ground.sensor
        self.pose = PoseStage(PoseCorrector(ground), on_drop=self._drop, on_warning=self._warn)
        integration = functools.partial(params.node_config, "scan_integrator")
        self.integration = IntegrationStage(
            integration("integrator"), integration("odometry"), integration("wait"),
            on_drop=self._drop, on_warning=self._warn,
        )
        colourisation = functools.partial(params.node_config, "colouriser")
        image_config = colourisation("image")
        self.namespace = params.namespace
        #: the graph's input topics by description key, as they resolve in the namespace
        self.topics = {key: description.absolute(key, params.namespace) for key in description.GRAPH_INPUTS}
        self.image_topic = image_topic(self.topics["image"], image_config)
        _, check_image, decode_image = image_input(image_config.image_transport)
        self.colourisation = ColourisationStage(
            colourisation("colouriser"), colourisation("sync"), colourisation("odometry"), colourisation("wait"),
            extrinsic_from_xyzrpy(colourisation("mount").camera_to_base),
            decode_cloud=lambda cloud: cloud,
            decode_image=decode_image, decode_camera=CameraInfoDecoder(), check_image=check_image,
            on_drop=self._drop, on_warning=self._warn, on_unmatched=self._unmatched,
        )
        self.model = model
        if feature_config is None:
            if model is not None and model.feature_config:
                feature_config = feature_config_from_dict(model.feature_config)
            else:
                feature_config = params.config("feature_extractor", FeatureConfig)  # the training-only settings
        if colour_reference is None and model is not None:
            colour_reference = model.colour_reference
        self.extractor = FeatureExtractor(feature_config, colour_reference) if extract_features else None
        self.features = None if self.extractor is None else FeatureStage(
            self.extractor, params.node_config("feature_extractor", "observation"), on_warning=self._warn)
        self.classification = None
        if model is not None:
            if self.extractor is None:
                raise ConfigError("classifying needs the features: extract_features=False is not possible with a model")
            check_features(model, self.extractor.feature_names)
            self.classification = ClassificationStage(model, params.node_config("classifier", "classification"),
                                                      params.node_config("classifier", "smoothing"),
                                                      on_warning=self._warn)
        #: the plant mapper's core (the node's): fed every classified frame
        self.plant_map = PlantMap(params.node_config("plant_mapper", "map"), on_warning=self._warn)
        #: the stages built, by node, in the graph's order (feature and classification stages only when used)
        self.stages = {name: stage for name, stage in zip(description.NODE_NAMES, (
            self.pose, self.integration, self.colourisation, self.features, self.classification, self.plant_map))
            if stage is not None}
        self.last_ground = (0.0, 0.0, 0.0)
        if frame_stride < 1:
            raise ConfigError(f"frame_stride={frame_stride} must be >= 1")
        # A training table needs only every n-th frame.  Every message still goes through the stages up to the
        # colouriser (their state must see every scan); the other frames are not featured, classified nor
        # returned, as frames a busy feature extractor skips: their points are observed by a later frame.
        self.frame_stride = frame_stride
        self.frames_seen = 0
        # A simulated line-scan recording's ground truth (run_recording sets it): a LaserScan has no labels, so
        # they are joined to each scan's returns here, at the graph's door, and travel through every stage.
        self.scan_truth = None

    @property
    def scan_input(self) -> str:
        """The graph input the pose corrector reads (description key): the lidar cloud or the line scan."""
        return "scan" if self.sensor == "linescan" else "lidar_points"

    def _drop(self, reason: str, detail: str) -> None:
        self.drops[reason] = self.drops.get(reason, 0) + 1

    def _unmatched(self, reason: str, detail: str) -> None:
        self.unmatched[reason] = self.unmatched.get(reason, 0) + 1

    def _warn(self, reason: str, text: str) -> None:
        self.warnings.append(f"{reason}: {text}")

    # -- inputs (decoded rclpy messages) -------------------------------------------------------------------
    def feed(self, topic: str, msg: Any) -> list[FrameResult]:
        """Process one recorded message; the frames it completed. Bad messages are counted, never raised."""
        from weedseg_ros.core.stages.reports import drop_reason

        try:
            return self._feed(topic, msg)
        except WeedsegError as err:
            self._drop(drop_reason(err), f"{topic}: {err}")
            return []

    def _feed(self, topic: str, msg: Any) -> list[FrameResult]:
        from weedseg_ros.msgs.geometry import imu_to_rotation, odometry_to_matrix
        from weedseg_ros.msgs.time import stamp_to_ns

        topics = self.topics
        if topic == topics["odom"]:
            stamp_ns, T_odom_base = odometry_to_matrix(msg)
            ready = self.integration.add_odometry(stamp_ns, T_odom_base)
            frames = self.colourisation.add_odometry(stamp_ns, T_odom_base)
            return self._integrated(ready) + self._finish(frames)
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if topic == self.image_topic:
            return self._finish(self.colourisation.add_image(stamp_ns, msg))
        if topic == topics["camera_info"]:
            return self._finish(self.colourisation.add_camera_info(stamp_ns, msg))
        if topic == topics["imu"]:
            self.pose.corrector.update_imu_orientation(stamp_ns, imu_to_rotation(msg), msg.header.frame_id)
            return []
        scan = self.decode_scan(topic, msg, stamp_ns)
        if scan is None:
            return []
        levelled, estimate = self.pose.process(scan, stamp_ns)
        self.last_ground = (float(estimate.roll), float(estimate.pitch), float(estimate.z))
        self.colourisation.add_ground(stamp_ns, estimate.T_footprint_base)
        return self._integrated(self.integration.add_scan(stamp_ns, levelled))

    def decode_scan(self, topic: str, msg: Any, stamp_ns: int) -> np.ndarray | None:
        """The pose stage's input from a message of the lidar topic (a 3-D cloud, or a LaserScan's returns with
        the recording's ground truth when it has some), None for any other topic."""
        from weedseg_ros.msgs.laserscan import scan_to_cloud
        from weedseg_ros.msgs.pointcloud2 import cloud_to_array

        if topic == self.topics["lidar_points"] and self.sensor != "linescan":
            return np.array(cloud_to_array(msg, keep_organized=True), copy=True)
        if topic == self.topics["scan"] and self.sensor == "linescan":
            scan = scan_to_cloud(msg)
            return scan if self.scan_truth is None else self.scan_truth.attach_to_scan(scan, stamp_ns)
        return None

    def _integrated(self, ready: Iterable[tuple[int, np.ndarray]]) -> list[FrameResult]:
        frames = []
        for stamp_ns, cloud in ready:
            frames.extend(self.colourisation.add_cloud(stamp_ns, cloud))
        return self._finish(frames)

    def _finish(self, frames: Iterable[ColouredFrame]) -> list[FrameResult]:
        results = []
        for frame in frames:
            self.frames_seen += 1
            if (self.frames_seen - 1) % self.frame_stride:
                continue
            features = classified = None
            if self.features is not None:
                rgb = frame.rgb_image if self.features.needs_image else None  # as the node subscribes it
                features = self.features.process(frame.cloud, rgb, frame.stamp_ns)
                if self.classification is not None:
                    classified, _ = self.classification.classify(features, frame.cloud, frame.stamp_ns)
            results.append(FrameResult(frame.stamp_ns, frame, features, classified, self.last_ground,
                                       self._map(classified, frame.stamp_ns)))
        return results


    def _map(self, classified: np.ndarray | None, stamp_ns: int) -> np.ndarray | None:
        """The plant mapper's plants after ``classified`` (a refused cloud is a drop, as in the node)."""
        from weedseg_ros.core.stages.reports import drop_reason

        if classified is None:
            return None
        try:
            return self.plant_map.update(classified, stamp_ns)
        except WeedsegError as err:
            self._drop(drop_reason(err), f"plant mapper: {err}")
            return self.plant_map.plants


def _graph_topics(graph: OfflineGraph) -> list[str]:
    topics = graph.topics
    return [topics[graph.scan_input], topics["odom"], graph.image_topic, topics["camera_info"], topics["imu"]]


def _missing_inputs(graph: OfflineGraph, recorded: Mapping[str, str], as_graph: Mapping[str, str]) -> list[str]:
    """For each input no frame can do without (the scan, odometry, camera info) that ``as_graph`` (recorded
    topic -> the graph name it is read as) does not give: the input, and the recorded topics of its message type
    (``recorded``: topic -> type) with the ``--remap`` that reads them as it."""
    read = set(as_graph.values())
    outputs = {description.absolute(key, graph.namespace) for key in description.TOPICS} - set(graph.topics.values())
    lines = []
    for name in (graph.scan_input, "odom", "camera_info"):
        topic, msgtype = graph.topics[name], description.message_type(name)
        if topic in read:
            continue
        candidates = [t for t, kind in recorded.items()
                      if kind == msgtype and as_graph[t] not in _graph_topics(graph) and t not in outputs]
        hint = "; ".join(f"{t} ({msgtype}): give --remap {t}:={topic}" for t in candidates)
        lines.append(f"{topic} ({msgtype}): " + (hint or f"no {msgtype} topic recorded"))
    return lines


def run_recording(
    bag_dir: str | Path,
    *,
    param_files: Sequence[str | Path] | None = None,
    namespace: str = "/",
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    model: TrainedModel | None = None,
    feature_config: FeatureConfig | None = None,
    colour_reference: np.ndarray | None = None,
    extract_features: bool = True,
    max_frames: int | None = None,
    graph: OfflineGraph | None = None,
    frame_stride: int = 1,
    remap: Mapping[str, str] | None = None,
) -> Iterator[FrameResult]:
    """Frames of ``bag_dir`` processed by the graph's stages, in the order the recording completes them.

    ``remap`` (``--remap``): recorded topic -> the graph input it is read as (a driver's ``/velodyne_points`` as
    ``/lidar/points``).  A recording that lacks the scan, odometry or camera info input raises
    :class:`BagError` naming them and the recorded topics of their types.
    """
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.bag.types import message_class

    if graph is None:
        files = param_files_for(bag_dir, param_files)
        graph = OfflineGraph(GraphParameters.from_files(files, overrides, namespace=namespace), model=model, feature_config=feature_config,
                             colour_reference=colour_reference, extract_features=extract_features,
                             frame_stride=frame_stride)
    if graph.sensor == "linescan":
        from weedseg_ros.tools.gt_checks import ScanGroundTruth

        graph.scan_truth = ScanGroundTruth.from_bag(bag_dir, graph.namespace)
    produced = 0
    remap = dict(remap or {})
    with BagReader(bag_dir) as reader:
        if unknown := sorted(set(remap) - set(reader.topics)):
            raise BagError(f"remapped topics {unknown} are not in {bag_dir} (it has {sorted(reader.topics)})")
        as_graph = {t: remap.get(t, t) for t in reader.topics}  # recorded name -> the name the graph reads it as
        wanted = _graph_topics(graph)
        topics = [t for t in reader.topics if as_graph[t] in wanted]
        if len({as_graph[t] for t in topics}) < len(topics):
            raise ConfigError(f"remapping makes several recorded topics one graph input: "
                              f"{ {t: as_graph[t] for t in topics} }")
        inputs = [description.absolute(key) for key in description.GRAPH_INPUTS]
        namespaces = sorted({t[: -len(i)] for t in reader.topics for i in inputs if t.endswith(i) and len(t) > len(i)})
        hint = f"; recorded in a namespace? give --namespace {namespaces[0]}" if namespaces else ""
        if not topics:
            raise BagError(f"{bag_dir} holds none of the graph's input topics {wanted}: it has "
                           f"{sorted(reader.topics)}{hint}; " + "; ".join(_missing_inputs(graph, reader.topics, as_graph)))
        if missing := _missing_inputs(graph, reader.topics, as_graph):
            raise BagError(f"{bag_dir} lacks graph input(s), so no frame can come: " + "; ".join(missing) + hint)
        if graph.image_topic not in as_graph.values():  # else colour would silently never come
            recorded = recorded_image_transport(as_graph.values(), graph.namespace)
            hint = (f"it has them on {image_topic(graph.topics['image'], ImageInputConfig(recorded))}: set the "
                    f"colouriser's image_transport to {recorded}" if recorded is not None else
                    f"camera topics in it: {sorted(t for t in reader.topics if 'image' in t or 'camera' in t) or 'none'}")
            print(f"warning: {bag_dir} has no {graph.image_topic}, so nothing can be coloured; {hint}", file=sys.stderr)
        for topic in topics:  # a type that is not installed is a set-up problem, not one damaged message
            message_class(reader.topics[topic])
        for message in reader.messages(topics):
            try:
                decoded = reader.decode(message)
            except BagError as err:  # one damaged message is a drop, as it would be for a node
                graph._drop("undecodable_message", str(err))
                continue
            for result in graph.feed(as_graph[message.topic], decoded):
                yield result
                produced += 1
                if max_frames is not None and produced >= max_frames:
                    return


def recorded_image_transport(topics: Iterable[str], namespace: str = "/") -> str | None:
    """The image transport of a recording's camera topic (raw first), None if it has neither."""
    base = description.absolute("image", namespace)
    return next((t for t in IMAGE_TRANSPORTS if image_topic(base, ImageInputConfig(t)) in topics), None)


def recording_images(bag_dir: str | Path, *, every: int = 1, limit: int | None = None,
                     transport: str | None = None, namespace: str = "/",
                     remap: Mapping[str, str] | None = None) -> Iterator[np.ndarray]:
    """The recording's camera images as RGB arrays (every ``every``-th, at most ``limit``), from the topic of
    ``transport`` (the colouriser's ``image_transport``: the images the graph colours with) or, if None, the
    raw image topic, else its ``/compressed`` one; ``remap`` as in :func:`run_recording`."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.image import image_input

    with BagReader(bag_dir) as reader:
        recorded = {(remap or {}).get(t, t): t for t in reader.topics}  # the graph's name -> the recorded one
        base = description.absolute("image", namespace)
        transport = transport if transport is not None else recorded_image_transport(recorded, namespace)
        topic = None if transport is None else image_topic(base, ImageInputConfig(transport))
        if topic not in recorded:
            raise BagError(f"{bag_dir} has no {topic or base} topic" + ("" if transport is not None else f" (nor {base}/compressed)"))
        _, _, decode = image_input(transport)
        count = 0
        for index, message in enumerate(reader.messages([recorded[topic]])):
            if index % every:
                continue
            yield decode(reader.decode(message))[0]
            count += 1
            if limit is not None and count >= limit:
                return


def recording_focal_length(bag_dir: str | Path, *, namespace: str = "/", remap: Mapping[str, str] | None = None) -> float:
    """The horizontal focal length [px] of the published image of the recording's first CameraInfo (binning and
    ROI applied, as the colouriser projects with it); ``remap`` as in :func:`run_recording`."""
    from weedseg_ros.bag.reader import BagReader
    from weedseg_ros.msgs.camera_info import camera_info_to_model

    topic = description.absolute("camera_info", namespace)
    with BagReader(bag_dir) as reader:
        recorded = {(remap or {}).get(t, t): t for t in reader.topics}
        if topic not in recorded:
            raise BagError(f"{bag_dir} has no {topic} topic: its focal length is unknown")
        for message in reader.messages([recorded[topic]]):
            return float(camera_info_to_model(reader.decode(message)).K_image[0, 0])
    raise BagError(f"{bag_dir}: {topic} holds no message")


# -- feature tables for training and evaluation -------------------------------------------------------------
def _visible_rows(cloud: np.ndarray) -> np.ndarray:
    """Indices of points that took a colour from the image."""
    return np.flatnonzero(visible_mask(cloud))


def frame_rows(result: FrameResult, max_points: int | None, rng: np.random.Generator) -> np.ndarray:
    """The rows of a frame's cloud that enter a table: visible points, at most ``max_points`` (random)."""
    cloud = (result.features if result.features is not None else result.coloured.cloud).reshape(-1)
    rows = _visible_rows(cloud)
    if max_points is not None and rows.size > max_points:
        rows = np.sort(rng.choice(rows, size=max_points, replace=False))
    return rows


def load_feature_table(
    bags: Sequence[str | Path],
    feature_config: FeatureConfig,
    colour_reference: np.ndarray | None = None,
    max_frames: int | None = None,
    *,
    max_points_per_frame: int | None = 3000,
    param_files: Sequence[str | Path] | None = None,
    namespace: str = "/",
    random_state: int = 0,
    progress: bool = False,
    frame_stride: int = 1,
    remap: Mapping[str, str] | None = None,
):
    """Features of the visible points of every frame the graph produces from ``bags``, as a FeatureTable.

    With a colour normalisation and no ``colour_reference`` given, the reference is computed from the
    recordings' own images first (the training recordings define it; it is then stored with the model).
    ``max_points_per_frame`` subsamples each frame and ``frame_stride`` takes every n-th frame only
    (consecutive integrated clouds share most points); ``remap`` as in :func:`run_recording`.
    """
    from weedseg_ros.core.colour import unpack_rgb
    from weedseg_ros.tools.training import FeatureTable

    if not bags:
        raise BagError("no recordings given")
    params = {bag: GraphParameters.from_files(param_files_for(bag, param_files), namespace=namespace)  # said once each
              for bag in bags}
    if colour_reference is None and feature_config.normalisation != "none" and "colour" in feature_config.resolved_groups:
        images = (img for bag in bags for img in recording_images(
            bag, every=5, transport=params[bag].config("colouriser", ImageInputConfig).image_transport, namespace=namespace,
            remap=remap))
        colour_reference = FeatureExtractor.compute_colour_reference(images, feature_config.normalisation)
    feature_names = FeatureExtractor(feature_config, colour_reference).feature_names
    rng = np.random.default_rng(random_state)
    tables = []
    frame_index = 0
    for bag in bags:
        graph = OfflineGraph(params[bag], feature_config=feature_config, colour_reference=colour_reference,
                             frame_stride=frame_stride)
        results = run_recording(bag, graph=graph, max_frames=max_frames, remap=remap)
        if progress:
            from tqdm import tqdm

            results = tqdm(results, desc=f"features {Path(bag).name}", unit="frame")
        for result in results:
            cloud = result.features.reshape(-1)
            rows = frame_rows(result, max_points_per_frame, rng)
            if rows.size == 0:
                frame_index += 1
                continue
            names = cloud.dtype.names or ()
            selected = cloud[rows]
            X = features_from_cloud(selected, feature_names)
            gt = np.asarray(selected["gt_label"]) if "gt_label" in names else np.full(rows.size, NO_LABEL, np.uint8)
            xyz = np.column_stack([selected["x"], selected["y"], selected["z"]]).astype(np.float32)
            rgb = unpack_rgb(np.asarray(selected["rgb"], np.float32)) if "rgb" in names else None
            tables.append(FeatureTable(X=X, feature_names=feature_names, gt_label=gt, xyz=xyz,
                                       frame=np.full(rows.size, frame_index, np.int32), rgb=rgb,
                                       colour_reference=colour_reference, feature_config=feature_config))
            frame_index += 1
    if not tables:
        raise BagError(f"the graph produced no coloured frame from {[str(b) for b in bags]} (no point in the "
                       "camera image: are lidar_to_base and camera_to_base right? see --params)")
    table = FeatureTable.concatenate(tables)
    table.colour_reference = colour_reference
    table.feature_config = feature_config
    return table


# -- command line ------------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="rosbag2 recording directory")
    add_params_argument(parser)
    parser.add_argument("--model", help="model file: also classify and, with ground truth, report accuracy")
    parser.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")


def run(args: argparse.Namespace) -> int:
    model = load_model(args.model) if args.model else None
    files = param_files_for(args.bag, args.params)
    graph = OfflineGraph(GraphParameters.from_files(files, namespace=args.namespace), model=model)
    frames = correct = labelled = 0
    for result in run_recording(args.bag, graph=graph, max_frames=args.max_frames, remap=parse_remaps(args.remap)):
        frames += 1
        cloud = (result.classified if result.classified is not None else result.coloured.cloud).reshape(-1)
        rows = _visible_rows(cloud)
        line = f"frame {frames:4d} stamp {result.stamp_ns / 1e9:.3f} s: {cloud.shape[0]} points, {rows.size} visible"
        if result.classified is not None and "gt_label" in (cloud.dtype.names or ()):
            gt = np.asarray(cloud["gt_label"])[rows]
            predicted = np.asarray(cloud["label"])[rows]
            known = gt <= 2
            labelled += int(known.sum())
            correct += int((gt[known] == predicted[known]).sum())
            line += f", accuracy {np.mean(gt[known] == predicted[known]):.4f}" if known.any() else ""
        print(line)
    print(f"{frames} frames; drops {graph.drops or 'none'}")
    if labelled:
        print(f"overall accuracy on {labelled} labelled visible points: {correct / labelled:.4f}")
    return 0 if frames else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point (also reachable as ``weedseg_ros run-offline``)."""
    from weedseg_ros.tools.cli import console_main

    return console_main("weedseg_ros run-offline", __doc__.splitlines()[0], add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
