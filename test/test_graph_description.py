"""The graph description (weedseg_ros/graph.py) is the one place the graph is written: no topic name of the
graph as a literal anywhere else in the package; the node shells, weedseg_all, the launch file, the offline
runner and the docs' topic table all come out of it."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from weedseg_ros import graph

REPO = Path(__file__).resolve().parents[1]
SCANNED = [REPO / "weedseg_ros", REPO / "launch", REPO / "examples"]
DESCRIPTION = REPO / "weedseg_ros" / "graph.py"
#: an inline comment that says a string equal to a topic name is something else (a frame id, say)
NOT_A_TOPIC = "# not a topic"


def _topic_patterns() -> list[tuple[str, re.Pattern]]:
    """A multi-segment name (``weedseg/levelled``) anywhere in a string, with or without its leading slash; a
    one-segment name (``odom``, also a frame's name) with its leading slash only."""
    patterns = []
    for entry in (*graph.TOPICS.values(), *graph.SIM_TOPICS.values()):
        name = entry.name.lstrip("/")
        prefix = "/?" if "/" in name else "/"
        patterns.append((entry.name, re.compile(rf"(?<![\w.]){prefix}{re.escape(name)}(?![\w/])")))
    return patterns


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                ids.add(id(first.value))
    return ids


def topic_literals(source: str) -> list[tuple[int, str, str]]:
    """``(line, topic, literal)`` for each string constant of ``source`` (docstrings and lines marked
    ``# not a topic`` aside) that writes a topic name of the graph."""
    tree = ast.parse(source)
    skip = _docstrings(tree)
    lines = source.splitlines()
    found = []
    patterns = _topic_patterns()
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Constant) and isinstance(node.value, str)) or id(node) in skip:
            continue
        if any(NOT_A_TOPIC in lines[n - 1] for n in range(node.lineno, (node.end_lineno or node.lineno) + 1)):
            continue
        for name, pattern in patterns:
            if pattern.search(node.value):
                found.append((node.lineno, name, node.value))
    return found


def test_the_grep_finds_topic_names_in_code_but_not_in_docstrings_or_frame_names():
    source = '''"""Subscribes /odom and weedseg/levelled."""
import x
A = "weedseg/levelled"
B = f"-r {x}:=/front/camera/image_raw"
C = "odom"  # the odom frame
D = "/odom"
E = "publish /weedseg/plants/markers for RViz"
F = ["/odom", "odom "]  # not a topic
def f():
    """On /diagnostics."""
    return "weedseg/levelled_old", "/odometry"
'''
    found = sorted((line, name) for line, name, _ in topic_literals(source))
    assert found == [(3, "weedseg/levelled"), (4, "camera/image_raw"), (6, "odom"), (7, "weedseg/plants/markers")]


def test_no_topic_name_of_the_graph_is_written_outside_the_description():
    offenders = []
    for root in SCANNED:
        for path in sorted(root.rglob("*.py")):
            if path == DESCRIPTION:
                continue
            for line, name, literal in topic_literals(path.read_text()):
                offenders.append(f"{path.relative_to(REPO)}:{line}: {name} in {literal!r}")
    assert offenders == [], "topic names written outside weedseg_ros/graph.py:\n" + "\n".join(offenders)


def test_the_description_is_consistent():
    assert graph.NODE_NAMES == ("pose_corrector", "scan_integrator", "colouriser", "feature_extractor",
                                "classifier", "plant_mapper")
    for spec in graph.NODES:
        for port in (*spec.inputs, *spec.outputs):
            assert port.topic in graph.TOPICS, f"{spec.name}: unknown topic {port.topic}"
            assert port.qos in graph.QOS_CLASSES
        assert len({p.topic for p in spec.inputs}) == len(spec.inputs)
        assert len({c.key for c in spec.configs}) == len(spec.configs)
        for use in spec.configs:
            assert graph.resolve(use.cls).__dataclass_fields__, use.cls
        graph.resolve(spec.stage)
    # the feature settings are the model file's, no node's config; the calibration configs are unprefixed (the
    # parameter file's one /** section) and a node that checks odometry frames declares the frame names
    for spec in graph.NODES:
        uses = {use.cls.rpartition(":")[2]: use for use in spec.configs}
        assert "FeatureConfig" not in uses, spec.name
        assert all(uses[c].prefix == "" for c in ("FramesConfig", "CameraMountConfig", "GroundConfig") if c in uses)
        if any(port.topic == "odom" for port in spec.inputs):
            assert graph.FRAMES in spec.configs, spec.name
    # the QoS rule: sensors best effort, odometry and IMU their own depth, node to node reliable, the
    # feature description latched
    for spec in graph.NODES:
        for port in spec.inputs:
            wanted = ("latched" if port.topic == "feature_description" else "state" if port.topic in ("odom", "imu")
                      else "sensor" if port.topic in graph.GRAPH_INPUTS else "output")
            assert port.qos == wanted, (spec.name, port.topic)
        for port in spec.outputs:
            assert port.qos == ("latched" if port.topic == "feature_description" else "output"), (spec.name, port.topic)
    # every node output but the graph's own outputs is some node's input, and every input is published by a
    # node or is an external input
    assert set(graph.GRAPH_INPUTS) == {"lidar_points", "scan", "imu", "odom", "image", "camera_info"}
    assert set(graph.GRAPH_OUTPUTS) == {"overlay", "plants", "weed_targets", "plant_markers", "map"}
    # data-flow order: a node reads only what earlier nodes (or the outside) publish
    published = set(graph.GRAPH_INPUTS)
    for spec in graph.NODES:
        assert {i.topic for i in spec.inputs} <= published, spec.name
        published |= {o.topic for o in spec.outputs}
    assert graph.absolute("odom", "/robot1") == "/robot1/odom"
    assert graph.absolute("diagnostics", "/robot1") == "/diagnostics"
    assert graph.absolute("image", transport="compressed") == "/camera/image_raw/compressed"


def test_weedseg_all_and_the_process_list_are_the_descriptions_nodes():
    from weedseg_ros.nodes.all_in_one import NODE_CLASSES
    from weedseg_ros.tools.graph import GRAPH_NODES

    assert [cls.spec for cls in NODE_CLASSES] == list(graph.NODES)
    assert GRAPH_NODES == tuple((spec.name, spec.module) for spec in graph.NODES)
    for cls, spec in zip(NODE_CLASSES, graph.NODES):
        assert cls.__module__ == spec.module


def test_the_launch_file_follows_the_description(monkeypatch):
    from test_node_all_in_one import _launch_nodes

    monkeypatch.setattr(graph, "NODES", graph.NODES[:2])  # a shorter graph: the launch file follows it
    nodes, _ = _launch_nodes()
    assert [k["name"] for k in nodes] == ["pose_corrector", "scan_integrator"]


def test_the_offline_runner_builds_the_descriptions_stages_in_its_order(tmp_path):
    from weedseg_ros.core.classifier import KMeansClassifier
    from weedseg_ros.core.features import FeatureConfig, FeatureExtractor
    from weedseg_ros.core.model_file import TrainedModel
    from weedseg_ros.tools.runner import GraphParameters, OfflineGraph

    import numpy as np

    config = FeatureConfig(groups=("range",))
    names = FeatureExtractor(config).feature_names
    model = TrainedModel(KMeansClassifier(np.stack([np.zeros(len(names)), np.ones(len(names))]), np.array([0, 1])),
                         names)
    params = GraphParameters.from_files([], {"colouriser": {"sync.queue_size": 7}, "plant_mapper": {"voxel_size": 0.03}})
    offline = OfflineGraph(params, model=model, feature_config=config)
    assert list(offline.stages) == list(graph.NODE_NAMES)
    for spec in graph.NODES:
        assert type(offline.stages[spec.name]) is graph.resolve(spec.stage), spec.name
    # the configs are the description's, with its prefixes, from each node's own parameters
    assert offline.colourisation.sync.queue_size == 7
    assert offline.plant_map.config.voxel_size == 0.03
    assert set(offline.topics) == set(graph.GRAPH_INPUTS)
    stages = OfflineGraph(params, extract_features=False).stages
    assert list(stages) == ["pose_corrector", "scan_integrator", "colouriser", "plant_mapper"]


_SETTINGS = {  # parameters that switch every conditional port of the description
    "pose_corrector": {"sensor": "linescan", "imu_mode": "replace", "lidar_to_base": [0.0, 0.0, 0.6, 0.0, 0.6, 0.0]},
    "classifier": {"publish_overlay": False},
    "plant_mapper": {"publish_markers": False},
}


def _check_endpoint(node, port, endpoint) -> None:
    """Type and QoS class of a subscription or publisher are its port's."""
    from weedseg_ros.nodes.ports import qos_profile

    assert endpoint.msg_type.__name__ == graph.message_type(port.topic).rsplit("/", 1)[-1], endpoint.topic_name
    wanted, got = qos_profile(node, port.qos), endpoint.qos_profile
    assert (got.reliability, got.durability) == (wanted.reliability, wanted.durability), endpoint.topic_name
    if not getattr(port, "heavy", False):  # a heavy input's depth is 1 with qos.newest_only
        assert got.depth == wanted.depth, endpoint.topic_name


@pytest.mark.parametrize("switched", [False, True], ids=["defaults", "switched"])
def test_each_running_nodes_topics_are_its_description(context, tmp_path, switched):
    """Subscriptions and publishers of each node (defaults, then every conditional port switched) are exactly
    the description's ports whose ``when`` holds: the always-there ports, plus the conditional ones."""
    from rclpy.parameter import Parameter

    from test_node_all_in_one import model_for
    from weedseg_ros.nodes.all_in_one import NODE_CLASSES

    groups = ["range"] if switched else ["range", "colour", "gray"]
    model = model_for(groups, tmp_path)
    conditional_on = {  # which conditional ports are there, by node, under these settings
        "pose_corrector": {"scan", "imu"} if switched else {"lidar_points"},
        "feature_extractor": set() if switched else {"coloured_image"},
        "classifier": set() if switched else {"coloured_image", "overlay"},
        "plant_mapper": set() if switched else {"plant_markers"},
    }
    for cls in NODE_CLASSES:
        spec = cls.spec
        values = dict(_SETTINGS.get(spec.name, {}) if switched else {})
        if spec.name in ("feature_extractor", "classifier"):
            values.update(model_path=model, groups=groups)
        overrides = [Parameter(k, value=v) for k, v in values.items()]
        node = cls(context=context, parameter_overrides=overrides)
        try:
            wanted = conditional_on.get(spec.name, set())
            inputs = {graph.absolute(p.topic) for p in spec.inputs if not p.when or p.topic in wanted}
            outputs = {graph.absolute(p.topic) for p in spec.outputs if not p.when or p.topic in wanted}
            assert {s.topic_name for s in node.subscriptions} - {"/parameter_events"} == inputs, spec.name
            builtin = {"/rosout", "/parameter_events", graph.absolute("diagnostics")}
            assert {p.topic_name for p in node.publishers} - builtin == outputs, spec.name
            for endpoint, ports in ((s, spec.inputs) for s in node.subscriptions):
                port = next((p for p in ports if graph.absolute(p.topic) == endpoint.topic_name), None)
                if port is not None:
                    _check_endpoint(node, port, endpoint)
            for endpoint in node.publishers:
                port = next((p for p in spec.outputs if graph.absolute(p.topic) == endpoint.topic_name), None)
                if port is not None:
                    _check_endpoint(node, port, endpoint)
        finally:
            node.destroy_node()


ARCHITECTURE = REPO / "docs" / "ARCHITECTURE.md"
TABLE_BEGIN, TABLE_END = "<!-- topic table: weedseg_ros.graph.topic_table() -->\n", "<!-- end of topic table -->"


def _docs_with_table(text: str) -> str:
    head, rest = text.split(TABLE_BEGIN, 1)
    return head + TABLE_BEGIN + graph.topic_table() + TABLE_END + rest.split(TABLE_END, 1)[1]


def test_the_docs_topic_table_is_the_descriptions():
    text = ARCHITECTURE.read_text()
    assert TABLE_BEGIN in text and TABLE_END in text
    assert text == _docs_with_table(text), "run: PYTHONPATH=. python test/test_graph_description.py --write"


def test_the_readme_manipulator_table_lists_the_plant_mappers_outputs():
    text = (REPO / "README.md").read_text()
    rows = re.findall(r"^\| `(weedseg/[\w/]+)` \| ([\w/]+) \|", text, re.M)
    spec = graph.node("plant_mapper")
    expected = {(graph.topic(o.topic), graph.message_type(o.topic).replace("/msg/", "/")) for o in spec.outputs}
    assert set(rows) == expected


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: test_graph_description.py --write  (rewrites the topic table of docs/ARCHITECTURE.md)")
    ARCHITECTURE.write_text(_docs_with_table(ARCHITECTURE.read_text()))
