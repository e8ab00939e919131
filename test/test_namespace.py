"""The graph in a namespace (``__ns``, ``ros2 launch ... namespace:=``): relative topics, ``/**/`` sections.

Two robots (or two camera-lidar pairs) on one DDS domain run the graph twice, each under its own namespace.
Topics must then move with the namespace, and config/weedseg.yaml must still reach the nodes: a bare
``pose_corrector:`` section only matches ``/pose_corrector``, so a namespaced node would silently run with
default calibration.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import PointCloud2

from test_node_harness import Harness
from test_node_pose_corrector import BASE_HEIGHT, LIDAR_HEIGHT, T0, ground_cloud
from weedseg_ros.msgs.geometry import pose_to_matrix
from weedseg_ros.msgs.pointcloud2 import array_to_cloud
from weedseg_ros.nodes.colouriser import ColouriserNode
from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode
from weedseg_ros.tools.runner import GraphParameters, section_matches_node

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
        assert node.count_publishers("/weedseg/ground") == 0  # nothing in the root namespace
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
        ("/**/pose_corr.ctor", "/pose_corrector", False),  # no regular expressions
    ],
)
def test_section_matching_follows_rcl(section, node, applies):
    assert section_matches_node(section, node) is applies


def test_offline_tools_read_namespace_wildcard_sections(tmp_path):
    params = GraphParameters.from_files([PARAMS, calibration_file(tmp_path)])
    assert params.node("pose_corrector")["nominal_height"] == pytest.approx(BASE_HEIGHT)
    assert params.node("colouriser")["lidar_to_base"][2] == pytest.approx(LIDAR_HEIGHT)
    assert "nominal_height" not in params.node("colouriser")
    defaults = GraphParameters.from_files([PARAMS])
    assert all(defaults.node(name) for name in ("pose_corrector", "classifier")), "weedseg.yaml sections not read"
    assert np.all(np.asarray(defaults.node("colouriser")["camera_to_base"]) == 0.0)
