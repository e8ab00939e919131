"""The node graph, described once: its topics, its nodes (inputs, outputs, configs, stage) and its order.

Everything that names a topic of the graph or lists its nodes reads it from here: the node shells
(:mod:`weedseg_ros.nodes.ports`), ``weedseg_all``, the launch file, the offline runner, the tools' topic maps
and the topic table of docs/ARCHITECTURE.md (:func:`topic_table`, kept equal by a test).

Topic names are the nodes' defaults, **relative** (``__ns`` prefixes them, ``-r`` remaps them) except
``/diagnostics``; :func:`absolute` gives a name as it resolves in a namespace.  An input's ``qos`` is its QoS
class: ``sensor`` (best effort, ``qos.input_depth``), ``state`` (odometry and IMU, ``qos.state_depth``),
``output`` (another weedseg node's output, ``qos.depth``) or ``latched`` (transient local).  A ``heavy`` input
keeps only the newest message while its node is busy (``qos.newest_only``).  A port with a ``when`` exists
only under that setting.  Config classes and stages are named ``module:Class`` and imported on demand
(:func:`resolve`), so this module imports nothing heavy.

Adding a node: one :class:`NodeSpec` in :data:`NODES` (and its topics in :data:`TOPICS`), its stage in
``weedseg_ros.core``, and a shell in ``weedseg_ros.nodes`` that subscribes and publishes through
:mod:`weedseg_ros.nodes.ports` (see docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, Mapping

__all__ = ["Topic", "Input", "Output", "ConfigUse", "NodeSpec", "QOS_CLASSES", "FRAMES", "TOPICS", "SIM_TOPICS", "NODES",
           "NODE_NAMES", "ALL_IN_ONE", "GRAPH_INPUTS", "GRAPH_OUTPUTS", "node", "topic", "message_type", "absolute",
           "subscribers", "publishers", "input_subscribers", "resolve", "topic_table"]

QOS_CLASSES = ("sensor", "state", "output", "latched")


@dataclasses.dataclass(frozen=True)
class Topic:
    """A topic of the graph: default name, ROS 2 type, what it carries.  ``transports``: other image_transport
    encodings of an image topic, ``{transport: message type}``, on ``<name>/<transport>``."""

    name: str
    type: str
    doc: str
    transports: Mapping[str, str] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Input:
    """A subscription: ``topic`` is a key of :data:`TOPICS`; ``expected``: its silence makes the status WARN."""

    topic: str
    qos: str
    heavy: bool = False
    expected: bool = True
    when: str = ""


@dataclasses.dataclass(frozen=True)
class Output:
    """A publisher (``topic``: a key of :data:`TOPICS`)."""

    topic: str
    qos: str = "output"
    when: str = ""


@dataclasses.dataclass(frozen=True)
class ConfigUse:
    """A config class a node declares: ``key`` (how the node and the runner refer to it), ``cls``
    (``module:Class``), parameter ``prefix`` and ``offline`` (the offline runner builds it too; False: the
    shell's own settings, e.g. queue sizes, model path).  The calibration (:data:`FRAMES`, the extrinsics'
    fields) is unprefixed: the parameter file's one ``/**`` section gives it to the nodes that declare it."""

    key: str
    cls: str
    prefix: str = ""
    offline: bool = True


@dataclasses.dataclass(frozen=True)
class NodeSpec:
    """One node: its name (= executable), shell module, stage (``module:Class``), configs, inputs, outputs."""

    name: str
    stage: str
    configs: tuple[ConfigUse, ...]
    inputs: tuple[Input, ...]
    outputs: tuple[Output, ...]
    doc: str

    @property
    def module(self) -> str:
        """The shell's module; its ``main`` is the console script ``name``."""
        return f"weedseg_ros.nodes.{self.name}"

    @property
    def executable(self) -> str:
        return self.name

    @property
    def shell(self) -> str:
        """The shell's node class, ``module:Class`` (``pose_corrector`` -> ``PoseCorrectorNode``)."""
        return f"{self.module}:{''.join(word.title() for word in self.name.split('_'))}Node"

    def input(self, key: str) -> Input:
        return _by_topic(self.inputs, key, self.name, "input")

    def output(self, key: str) -> Output:
        return _by_topic(self.outputs, key, self.name, "output")

    def config(self, key: str) -> ConfigUse:
        for use in self.configs:
            if use.key == key:
                return use
        raise KeyError(f"node {self.name} has no config {key!r}")


def _by_topic(ports: tuple[Any, ...], key: str, node_name: str, kind: str) -> Any:
    for port in ports:
        if port.topic == key:
            return port
    raise KeyError(f"node {node_name} has no {kind} {key!r}")


_PC2, _IMAGE, _POSE = "sensor_msgs/msg/PointCloud2", "sensor_msgs/msg/Image", "geometry_msgs/msg/PoseStamped"

#: Every topic of the graph by key: the external inputs first, then the nodes' outputs in data-flow order.
TOPICS: dict[str, Topic] = {
    "lidar_points": Topic("lidar/points", _PC2, "3-D lidar scans (any driver layout)"),
    "scan": Topic("scan", "sensor_msgs/msg/LaserScan", "line-scan lidar scans"),
    "imu": Topic("imu", "sensor_msgs/msg/Imu", "IMU orientation in imu_frame (optional)"),
    "odom": Topic("odom", "nav_msgs/msg/Odometry", "odom -> base_link (x, y, yaw used)"),
    "image": Topic("camera/image_raw", _IMAGE, "camera images",
                   transports={"compressed": "sensor_msgs/msg/CompressedImage"}),
    "camera_info": Topic("camera/camera_info", "sensor_msgs/msg/CameraInfo", "camera intrinsics"),
    "levelled": Topic("weedseg/levelled", _PC2, "the scan's returns in base_footprint (finite, flat), every input field"),
    "ground": Topic("weedseg/ground", _POSE, "base_link in base_footprint (roll, pitch, z)"),
    "integrated": Topic("weedseg/integrated", _PC2, "the integrated scans in odom, + age, point_id"),
    "coloured": Topic("weedseg/coloured", _PC2, "the buffer's points some image saw, + rgb, u, v, visible"),
    "coloured_image": Topic("weedseg/coloured/image", _IMAGE, "the matched image, restamped with the cloud's stamp"),
    "features": Topic("weedseg/features", _PC2,
                      "the points this image observes, every field + one FLOAT32 f_<group>_<name> per feature"),
    "feature_description": Topic("weedseg/features/description", "std_msgs/msg/String",
                                 "latched JSON: feature names, parameters, colour reference digest"),
    "classified": Topic("weedseg/classified", _PC2,
                        "reliable: the coloured buffer + label, confidence, n_obs (each point's fused label), point_id"),
    "overlay": Topic("weedseg/overlay", _IMAGE, "the classes drawn into the camera image"),
    "plants": Topic("weedseg/plants", _PC2,
                    "odom, one point per plant: x, y, z, radius, height, label, confidence, id, n_points, "
                    "first_seen, last_seen [s], treatable, distance_to_crop"),
    "weed_targets": Topic("weedseg/weed_targets", "geometry_msgs/msg/PoseArray",
                          "odom: the treatable weeds' stem feet"),
    "plant_markers": Topic("weedseg/plants/markers", "visualization_msgs/msg/MarkerArray",
                           "cylinders by class, ids as text"),
    "map": Topic("weedseg/map", _PC2, "odom voxels: label, confidence, n_obs, rgb (every map_period)"),
    "diagnostics": Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray",
                         "every node: input rates, processing time, drops by reason, events"),
}

#: The simulator's ground truth, recorded next to the graph's inputs; no node reads it.
SIM_TOPICS: dict[str, Topic] = {
    "true_pose": Topic("sim/true_pose", _POSE, "T_odom_base_link, 6-DoF"),
    "label_image": Topic("sim/label_image", _IMAGE, "mono8 class per pixel"),
    "scan_points": Topic("sim/scan_points", _PC2, "a line scan's beams with gt_label, gt_instance"),
}

_STAGES = "weedseg_ros.core.stages"
_ODOMETRY = ConfigUse("odometry", f"{_STAGES}.odometry:OdometryConfig", "odometry.")
#: The frame names, declared by the nodes that place or check data in frames.
FRAMES = ConfigUse("frames", "weedseg_ros.nodes.node:FramesConfig")

#: The on-robot nodes in data-flow order (the order weedseg_all, the launch file and the runner use).
NODES: tuple[NodeSpec, ...] = (
    NodeSpec(
        "pose_corrector", f"{_STAGES}.pose:PoseStage",
        (FRAMES, ConfigUse("ground", "weedseg_ros.core.ground:GroundConfig")),
        (Input("lidar_points", "sensor", when="sensor: cloud3d"), Input("scan", "sensor", when="sensor: linescan"),
         Input("imu", "state", when="imu_mode: replace or fuse")),
        (Output("levelled"), Output("ground")),
        "ground fit -> roll, pitch, z of base_link; the levelled scan"),
    NodeSpec(
        "scan_integrator", f"{_STAGES}.integration:IntegrationStage",
        (FRAMES, ConfigUse("wait", f"{_STAGES}.integration:IntegrationWaitConfig"),
         ConfigUse("integrator", "weedseg_ros.core.integrator:IntegratorConfig"), _ODOMETRY),
        (Input("levelled", "output"), Input("odom", "state")),
        (Output("integrated"),),
        "each scan placed in odom at its own stamp, integrated over max_scans"),
    NodeSpec(
        "colouriser", f"{_STAGES}.colourisation:ColourisationStage",
        (FRAMES, ConfigUse("mount", "weedseg_ros.core.colourise:CameraMountConfig"),
         ConfigUse("wait", f"{_STAGES}.colourisation:ColourisationWaitConfig"),
         ConfigUse("colouriser", "weedseg_ros.core.colourise:ColouriserConfig"),
         ConfigUse("sync", f"{_STAGES}.colourisation:SyncConfig", "sync."), _ODOMETRY,
         ConfigUse("image", f"{_STAGES}.colourisation:ImageInputConfig")),
        (Input("integrated", "output", heavy=True), Input("image", "sensor"), Input("camera_info", "sensor"),
         Input("odom", "state"), Input("ground", "output")),
        (Output("coloured"), Output("coloured_image")),
        "approximate-time match of cloud, image, camera info; projection with occlusion test"),
    NodeSpec(
        "feature_extractor", f"{_STAGES}.features:FeatureStage",
        (ConfigUse("node", "weedseg_ros.nodes.feature_extractor:FeatureExtractorNodeConfig", offline=False),
         ConfigUse("observation", "weedseg_ros.core.point_state:ObservationConfig", "observation.")),
        (Input("coloured", "output", heavy=True),
         Input("coloured_image", "output", heavy=True, when="the feature groups need the image")),
        (Output("features"), Output("feature_description", "latched")),
        "range / canopy / colour / texture / blob features of the points this image observes"),
    NodeSpec(
        "classifier", f"{_STAGES}.classification:ClassificationStage",
        (ConfigUse("node", "weedseg_ros.nodes.classifier:ClassifierNodeConfig", offline=False),
         ConfigUse("classification", f"{_STAGES}.classification:ClassificationConfig"),
         ConfigUse("smoothing", "weedseg_ros.core.smoothing:SmoothingConfig", "smoothing.")),
        (Input("features", "output"), Input("coloured", "output"),
         Input("feature_description", "latched", expected=False),
         Input("coloured_image", "output", expected=False, when="publish_overlay")),
        (Output("classified"), Output("overlay", when="publish_overlay")),
        "model prediction, per-point fusion, plant-object vote"),
    NodeSpec(
        "plant_mapper", "weedseg_ros.core.plant_map:PlantMap",
        (FRAMES, ConfigUse("node", "weedseg_ros.nodes.plant_mapper:PlantMapperNodeConfig", offline=False),
         ConfigUse("map", "weedseg_ros.core.plant_map:PlantMapConfig")),
        (Input("classified", "output", heavy=True),),
        (Output("plants"), Output("weed_targets"), Output("plant_markers", when="publish_markers"), Output("map")),
        "fused voxel map, plants with stable ids, treatable weeds"),
)

NODE_NAMES: tuple[str, ...] = tuple(spec.name for spec in NODES)

#: The all-in-one executable: every node of :data:`NODES` in one process.
ALL_IN_ONE = ("weedseg_all", "weedseg_ros.nodes.all_in_one")



def subscribers(key: str) -> tuple[str, ...]:
    """The nodes subscribing topic ``key`` (under any setting), in graph order."""
    return tuple(spec.name for spec in NODES if any(port.topic == key for port in spec.inputs))


def publishers(key: str) -> tuple[str, ...]:
    """The nodes publishing topic ``key`` (under any setting), in graph order."""
    return tuple(spec.name for spec in NODES if any(port.topic == key for port in spec.outputs))


#: The graph's external inputs (keys of :data:`TOPICS`): the topics a node subscribes that no node publishes.
GRAPH_INPUTS: tuple[str, ...] = tuple(key for key in TOPICS if subscribers(key) and not publishers(key))
#: The graph's outputs nobody in the graph subscribes (what a robot's other software reads).
GRAPH_OUTPUTS: tuple[str, ...] = tuple(key for key in TOPICS if publishers(key) and not subscribers(key))


def node(name: str) -> NodeSpec:
    """The :class:`NodeSpec` named ``name``."""
    for spec in NODES:
        if spec.name == name:
            return spec
    raise KeyError(f"no node {name!r} in the graph: {list(NODE_NAMES)}")


def topic(key: str, transport: str = "raw") -> str:
    """Default (relative) name of topic ``key`` (:data:`TOPICS` or :data:`SIM_TOPICS`), for an image in
    ``transport`` (``<name>/<transport>`` unless raw, as image_transport names them)."""
    name = (TOPICS.get(key) or SIM_TOPICS[key]).name
    return name if transport == "raw" else f"{name}/{transport}"


def message_type(key: str, transport: str = "raw") -> str:
    """ROS 2 type name of topic ``key`` in ``transport``."""
    entry = TOPICS.get(key) or SIM_TOPICS[key]
    return entry.type if transport == "raw" else entry.transports[transport]


def absolute(key: str, namespace: str = "/", transport: str = "raw") -> str:
    """Topic ``key`` as its relative default name resolves in ``namespace`` (``/robot1/odom``)."""
    name = topic(key, transport)
    if name.startswith("/"):
        return name
    prefix = namespace.strip("/")
    return f"/{prefix}/{name}" if prefix else f"/{name}"


def input_subscribers(namespace: str = "/") -> dict[str, int]:
    """How many nodes subscribe each graph input, by its name in ``namespace`` (what a replay waits for)."""
    return {absolute(key, namespace): len(subscribers(key)) for key in GRAPH_INPUTS}


def resolve(ref: str) -> Any:
    """The object a ``module:Name`` reference names (a config class, a stage)."""
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


def topic_table() -> str:
    """The Markdown topic table of docs/ARCHITECTURE.md: every topic, its type, publisher, subscribers."""
    rows = ["| topic | type | published by | subscribed by | content |", "|---|---|---|---|---|"]
    for key, entry in TOPICS.items():
        by = ["every node"] if key == "diagnostics" else list(publishers(key))
        subscribers = [s.name + (f" ({i.when})" if i.when else "")
                       for s in NODES for i in s.inputs if i.topic == key]
        name = f"`{entry.name}`" + "".join(f" (`{entry.name}/{t}` {v.rsplit('/', 1)[-1]})"
                                           for t, v in entry.transports.items())
        rows.append(f"| {name} | {entry.type.replace('/msg/', '/')} | {', '.join(by) or 'outside (input)'} | "
                    f"{', '.join(subscribers) or '-'} | {entry.doc} |")
    return "\n".join(rows) + "\n"
