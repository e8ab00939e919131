"""The graph in a namespace (``__ns``, ``ros2 launch ... namespace:=``): relative topics, ``/**/`` sections.

Two robots (or two camera-lidar pairs) on one DDS domain run the graph twice, each under its own namespace.
Topics must then move with the namespace, and config/weedseg.yaml must still reach the nodes: a bare
``pose_corrector:`` section only matches ``/pose_corrector``, so a namespaced node would silently run with
default calibration.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rclpy
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import PointCloud2

from test_node_harness import Harness
from test_node_pose_corrector import BASE_HEIGHT, LIDAR_HEIGHT, T0, ground_cloud
from weedseg_ros.errors import ConfigError
from weedseg_ros.msgs.geometry import pose_to_matrix
from weedseg_ros.msgs.pointcloud2 import array_to_cloud
from weedseg_ros.nodes.colouriser import ColouriserNode
from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode
from weedseg_ros.params import section_matches_node
from weedseg_ros.tools.runner import GraphParameters

PARAMS = Path(__file__).resolve().parents[1] / "config" / "weedseg.yaml"


def calibration_file(tmp_path: Path) -> Path:
    path = tmp_path / "robot.yaml"
    path.write_text(
        "/**/pose_corrector:\n  ros__parameters:\n"
        f"    nominal_height: {BASE_HEIGHT}\n"
        "    diagnostics.period: 0.2\n"
        "/**:\n  ros__parameters:\n"
        f"    lidar_to_base: [0.0, 0.0, {LIDAR_HEIGHT}, 0.0, 0.0, 0.0]\n"
    )
    return path


def test_namespaced_node_takes_the_parameter_file_and_namespaces_its_topics(context, tmp_path):
    cli = ["--ros-args", "-r", "__ns:=/robot1", "--params-file", str(PARAMS),
           "--params-file", str(calibration_file(tmp_path))]
    node = PoseCorrectorNode(context=context, cli_args=cli)
    harness = Harness(context, node)
    try:
        assert node.get_fully_qualified_name() == "/robot1/pose_corrector"
        assert node.get_parameter("nominal_height").value == pytest.approx(BASE_HEIGHT)
        assert node.get_parameter("lidar_to_base").value[2] == pytest.approx(LIDAR_HEIGHT)
        assert node.unknown_parameters() == []
        published = {p.topic_name for p in node.publishers}
        assert {"/robot1/weedseg/levelled", "/robot1/weedseg/ground", "/diagnostics"} <= published
        assert {s.topic_name for s in node.subscriptions} == {"/robot1/lidar/points"}

        ground = harness.collect("/robot1/weedseg/ground", PoseStamped)
        harness.deliver(node, "/robot1/lidar/points", array_to_cloud(ground_cloud(), "velodyne", T0))
        assert harness.spin_until(lambda: ground)
        assert pose_to_matrix(ground[0].pose)[2, 3] == pytest.approx(BASE_HEIGHT, abs=0.02)  # calibration applied
        assert node.diagnostics.received_total == {"/robot1/lidar/points": 1}  # named as resolved
        assert not {"/weedseg/levelled", "/weedseg/ground", "/lidar/points"} & (published | {s.topic_name for s in node.subscriptions})
    finally:
        harness.close()


def test_remapped_input_is_named_by_its_resolved_topic_in_diagnostics(context):
    cli = ["--ros-args", "-r", "camera/image_raw:=/front/image_color"]
    node = ColouriserNode(context=context, cli_args=cli)
    try:
        names = {s.topic_name for s in node.subscriptions}
        assert "/front/image_color" in names and "/camera/image_raw" not in names
        assert "/front/image_color" in node.diagnostics._expected
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("ros_args", "expected"),
    [
        ([], "/camera/image_raw/compressed"),
        (["-r", "__ns:=/robot1"], "/robot1/camera/image_raw/compressed"),
        (["-r", "camera/image_raw:=/front/image_color"], "/front/image_color/compressed"),  # as image_transport does
        (["-r", "__ns:=/robot1", "-r", "camera/image_raw:=front/image_color"], "/robot1/front/image_color/compressed"),
        (["-r", "/camera/image_raw/compressed:=/front/jpeg"], "/front/jpeg"),  # the full name still remaps
    ],
)
def test_compressed_images_follow_the_remapped_and_namespaced_image_topic(context, ros_args, expected):
    cli = ["--ros-args", *ros_args, "-p", "image_transport:=compressed"]
    node = ColouriserNode(context=context, cli_args=cli)
    try:
        images = [s.topic_name for s in node.subscriptions if s.topic_name.endswith(("compressed", "jpeg"))]
        assert images == [expected]
        assert expected in node.diagnostics._expected
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("section", "node", "applies"),
    [
        ("/**", "/pose_corrector", True),
        ("/**", "/robot1/pose_corrector", True),
        ("/**/pose_corrector", "/pose_corrector", True),
        ("/**/pose_corrector", "/a/b/pose_corrector", True),
        ("pose_corrector", "/pose_corrector", True),
        ("pose_corrector", "/robot1/pose_corrector", False),  # a bare name is the root namespace's node only
        ("/*/pose_corrector", "/robot1/pose_corrector", True),
        ("/*/pose_corrector", "/pose_corrector", False),
        ("/robot1/pose_corrector", "/robot2/pose_corrector", False),
        ("/**/pose_corrector", "/scan_integrator", False),
        ("/**/pose_corr.ctor", "/pose_corrector", False),  # no regular expressions: rcl refuses the file
        ("/**/pose-corrector", "/pose_corrector", False),
        ("robot1//pose_corrector", "/robot1/pose_corrector", False),
        ("/robot1/", "/robot1/pose_corrector", False),
        ("/robot1/**/pose_corrector", "/robot1/a/pose_corrector", True),
        ("/**/*", "/robot1/pose_corrector", True),
    ],
)
def test_section_matching_follows_rcl(context, tmp_path, section, node, applies):
    assert section_matches_node(section, node) is applies
    path = tmp_path / "params.yaml"
    path.write_text(f"{section}:\n  ros__parameters:\n    probe: 1.0\n")
    namespace, name = node.rsplit("/", 1)
    try:
        ros_node = rclpy.node.Node(name, namespace=namespace or "/", context=context, cli_args=["--ros-args", "--params-file", str(path)],
                                   automatically_declare_parameters_from_overrides=True)
    except RuntimeError as err:  # RCLInvalidROSArgsError: rcl refuses the section name, so it applies to nothing
        assert not applies and "params file" in str(err)
        with pytest.raises(ConfigError, match="not a node name"):  # and so do the offline tools
            GraphParameters.from_files([path])
        return
    assert GraphParameters.from_files([path], namespace=namespace or "/").node(name).get("probe") == (1.0 if applies else None)
    try:
        assert ros_node.has_parameter("probe") is applies  # the table is what rclpy does
    finally:
        ros_node.destroy_node()


def test_offline_tools_read_namespace_wildcard_sections(tmp_path):
    params = GraphParameters.from_files([PARAMS, calibration_file(tmp_path)])
    assert params.node("pose_corrector")["nominal_height"] == pytest.approx(BASE_HEIGHT)
    assert params.node("colouriser")["lidar_to_base"][2] == pytest.approx(LIDAR_HEIGHT)
    assert "nominal_height" not in params.node("colouriser")
    defaults = GraphParameters.from_files([PARAMS])
    assert all(defaults.node(name) for name in ("pose_corrector", "classifier")), "weedseg.yaml sections not read"
    assert np.all(np.asarray(defaults.node("colouriser")["camera_to_base"]) == 0.0)


PARAMETER_FILES = {
    # the package file's form, then a calibration that starts with /** (as `weedseg_ros simulate` writes it)
    "package.yaml": "/**/pose_corrector:\n  ros__parameters:\n    a: 1.0\n    b: 1.0\n    c: 1.0\n"
                    "/**/colouriser:\n  ros__parameters:\n    a: 1.0\n",
    "calibration.yaml": "/**:\n  ros__parameters:\n    a: 2.0\n    d: 2.0\n"
                        "/**/pose_corrector:\n  ros__parameters:\n    b: 2.0\n",
    # a user's override file: its /** repeats a slot that came first, so it loses to the per-node slots
    "override.yaml": "/**:\n  ros__parameters:\n    c: 3.0\n"
                     "pose_corrector:\n  ros__parameters:\n    e: 3.0\n"
                     "/robot1/pose_corrector:\n  ros__parameters:\n    f: 3.0\n"
                     "/*/colouriser:\n  ros__parameters:\n    g: 3.0\n"
                     "robot1:\n  colouriser:\n    ros__parameters:\n      h: 3.0\n",
    "nested.yaml": "/**:\n  pose_corrector:\n    ros__parameters:\n      a: 4.0\n      i: 4.0\n",
}


@pytest.mark.parametrize("namespace", ["/", "/robot1"])
@pytest.mark.parametrize("order", [("package.yaml", "calibration.yaml", "override.yaml", "nested.yaml"),
                                   ("calibration.yaml", "package.yaml"),
                                   ("override.yaml", "nested.yaml", "package.yaml", "calibration.yaml")])
def test_offline_tools_merge_parameter_files_exactly_as_rclpy(context, tmp_path, namespace, order):
    """The offline graph must run with the values the nodes get: compared with rclpy itself, not a table."""
    import yaml

    files = []
    for name in order:
        path = tmp_path / name
        path.write_text(PARAMETER_FILES[name])
        assert yaml.safe_load(path.read_text())  # well-formed
        files.append(str(path))
    offline = GraphParameters.from_files(files, namespace=namespace)
    cli = ["--ros-args", "-r", f"__ns:={namespace}"] + [arg for f in files for arg in ("--params-file", f)]
    for name in ("pose_corrector", "colouriser"):
        node = rclpy.node.Node(name, context=context, cli_args=cli, automatically_declare_parameters_from_overrides=True)
        try:
            online = {key: p.value for key, p in ((n, node.get_parameter(n)) for n in node.list_parameters([], 0).names) if len(key) == 1}
        finally:
            node.destroy_node()
        assert dict(offline.node(name)) == online, (name, namespace, order)
