"""nodes/parameters.py, node.py, diagnostics.py, run.py with real rclpy: parameters from config dataclasses, QoS, guarded callbacks, diagnostics."""

from __future__ import annotations

import dataclasses
import time
from typing import Optional

import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterType
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
from std_msgs.msg import String

from weedseg_ros.core.config import param, validate
from weedseg_ros.core.stages.reports import drop_reason
from weedseg_ros.errors import ConfigError, InputRejected, PointCloudFormatError, StampError
from weedseg_ros.nodes.node import CALIBRATION, FramesConfig, WeedsegNode
from weedseg_ros.nodes.parameters import declare_config
from weedseg_ros.nodes.run import run_nodes


@dataclasses.dataclass(frozen=True)
class SampleConfig:
    gain: float = param(1.5, "a gain", min=0.0, max=10.0)
    count: int = param(3, "a count", min=1, max=100)
    mode: str = param("fast", "a mode", choices=("fast", "slow"))
    offsets: tuple[float, ...] = param((0.0, 1.0), "offsets")
    ids: tuple[int, ...] = param((), "ids (empty by default)")
    enabled: bool = param(True, "a switch")
    limit: Optional[float] = param(None, "optional limit")

    def __post_init__(self) -> None:
        validate(self)


def make_node(context, name="sample", overrides=(), cli_args=None):
    return rclpy.node.Node(name, context=context, parameter_overrides=list(overrides), cli_args=cli_args)


def test_defaults_and_descriptors(context):
    node = make_node(context)
    try:
        config = declare_config(node, SampleConfig, "sample.")
        assert config == SampleConfig()
        gain = node.describe_parameter("sample.gain")
        assert gain.type == ParameterType.PARAMETER_DOUBLE
        assert gain.description == "a gain"
        assert gain.read_only
        assert gain.floating_point_range[0].from_value == 0.0
        assert gain.floating_point_range[0].to_value == 10.0
        count = node.describe_parameter("sample.count")
        assert (count.integer_range[0].from_value, count.integer_range[0].to_value) == (1, 100)
        assert "fast" in node.describe_parameter("sample.mode").additional_constraints
        assert node.describe_parameter("sample.offsets").type == ParameterType.PARAMETER_DOUBLE_ARRAY
        # An empty tuple default is an INTEGER_ARRAY, never rclpy's BYTE_ARRAY for [].
        assert node.describe_parameter("sample.ids").type == ParameterType.PARAMETER_INTEGER_ARRAY
        assert node.describe_parameter("sample.limit").type == ParameterType.PARAMETER_DOUBLE
        assert node.describe_parameter("sample.enabled").type == ParameterType.PARAMETER_BOOL
    finally:
        node.destroy_node()


def test_overrides_with_integers_for_doubles(context):
    overrides = [
        Parameter("gain", value=2),  # YAML-style integer for a double
        Parameter("offsets", value=[1, 2, 3]),
        Parameter("ids", value=[4, 5]),
        Parameter("limit", value=7.5),
        Parameter("mode", value="slow"),
    ]
    node = make_node(context, overrides=overrides)
    try:
        config = declare_config(node, SampleConfig)
        assert config.gain == 2.0 and isinstance(config.gain, float)
        assert config.offsets == (1.0, 2.0, 3.0)
        assert config.ids == (4, 5)
        assert config.limit == 7.5
        assert config.mode == "slow"
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    "override, name",
    [
        (Parameter("gain", value=11.0), "gain"),
        (Parameter("count", value=0), "count"),
        (Parameter("mode", value="medium"), "mode"),
        (Parameter("gain", value="high"), "gain"),
        (Parameter("offsets", value=[-1.0, float("nan")]), "offsets"),
    ],
)
def test_bad_values_raise_config_error_naming_the_parameter(context, override, name):
    node = make_node(context, overrides=[override])
    try:
        with pytest.raises(ConfigError, match=rf"parameter '{name}'"):
            declare_config(node, SampleConfig)
    finally:
        node.destroy_node()


def test_params_file_with_integer_for_double(context, tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text("sample:\n  ros__parameters:\n    gain: 4\n    count: 7\n    ids: [1, 2]\n")
    node = make_node(context, cli_args=["--ros-args", "--params-file", str(path)])
    try:
        config = declare_config(node, SampleConfig)
        assert (config.gain, config.count, config.ids) == (4.0, 7, (1, 2))
    finally:
        node.destroy_node()


def test_parameters_are_read_only_after_start(context):
    node = make_node(context)
    try:
        declare_config(node, SampleConfig)
        result = node.set_parameters([Parameter("gain", value=3.0)])[0]
        assert not result.successful
        assert node.get_parameter("gain").value == 1.5
    finally:
        node.destroy_node()


def test_shared_parameters_and_qos(context):
    node = WeedsegNode("shared", context=context, parameter_overrides=[Parameter("qos.input_reliability", value="reliable")])
    try:
        assert node.sensor_qos().reliability == ReliabilityPolicy.RELIABLE
        assert node.output_qos().reliability == ReliabilityPolicy.RELIABLE
        assert not any(node.has_parameter(name) for name in CALIBRATION)  # declared by the nodes that use them
    finally:
        node.destroy_node()
    node = WeedsegNode("shared_default", context=context)
    try:
        assert node.sensor_qos().reliability == ReliabilityPolicy.BEST_EFFORT
        assert node.sensor_qos().depth == 5
        assert node.state_qos().reliability == ReliabilityPolicy.BEST_EFFORT and node.state_qos().depth == 50
        assert node.output_qos().depth == 10
    finally:
        node.destroy_node()


def test_odometry_and_imu_subscriptions_keep_a_deep_queue(context):
    """Odometry at 50 Hz behind a node busy for a few scans must not be lost: qos.state_depth, not input_depth."""
    from weedseg_ros.nodes.colouriser import ColouriserNode
    from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode
    from weedseg_ros.nodes.scan_integrator import ScanIntegratorNode

    nodes = [ScanIntegratorNode(context=context, parameter_overrides=[Parameter("qos.state_depth", value=80)]),
             ColouriserNode(context=context, parameter_overrides=[Parameter("qos.state_depth", value=80)]),
             PoseCorrectorNode(context=context, parameter_overrides=[Parameter("qos.state_depth", value=80),
                                                                     Parameter("imu_mode", value="replace")])]
    try:
        depths = {(node.get_name(), sub.topic_name): sub.qos_profile.depth for node in nodes for sub in node.subscriptions}
        assert depths[("scan_integrator", "/odom")] == depths[("colouriser", "/odom")] == 80
        assert depths[("pose_corrector", "/imu")] == 80
        assert depths[("pose_corrector", "/lidar/points")] == depths[("colouriser", "/camera/image_raw")] == 5
    finally:
        for node in nodes:
            node.destroy_node()


def test_calibration_must_have_six_values(context):
    from weedseg_ros.nodes.colouriser import ColouriserNode
    from weedseg_ros.nodes.pose_corrector import PoseCorrectorNode

    with pytest.raises(ConfigError, match="parameter 'camera_to_base'"):
        ColouriserNode(context=context, parameter_overrides=[Parameter("camera_to_base", value=[0.0, 1.0])])
    with pytest.raises(ConfigError, match="parameter 'lidar_to_base'"):
        PoseCorrectorNode(context=context, parameter_overrides=[Parameter("lidar_to_base", value=[0.0, 1.0])])


def test_frame_ids_with_a_leading_slash_are_refused(context):
    node = make_node(context, overrides=[Parameter("odom_frame", value="/odom")])
    try:
        with pytest.raises(ConfigError, match="leading '/'"):
            declare_config(node, FramesConfig)
    finally:
        node.destroy_node()


def test_given_names_no_parameter_takes_are_reported_but_the_calibration_of_other_nodes(context):
    """One /** section holds the robot's calibration for the graph: a node that uses none of it (the plant
    mapper has no lidar) does not call it unknown; a typo is."""
    from weedseg_ros.nodes.plant_mapper import PlantMapperNode

    node = PlantMapperNode(context=context, parameter_overrides=[
        Parameter("lidar_to_base", value=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]), Parameter("odom_frame", value="map"),
        Parameter("map_perod", value=2.0)])
    try:
        assert node.frames.odom_frame == "map" and not node.has_parameter("lidar_to_base")
        assert node.unknown_parameters() == ["map_perod"]
    finally:
        node.destroy_node()


def test_no_private_rclpy_api():
    """rclpy's underscore names (its pybind module, a node's override and parameter dicts) change between
    releases without notice: the package uses the public API only."""
    import re
    from pathlib import Path

    private = re.compile(r"implementation_singleton|\b_rclpy\b|\._parameter_overrides|\._parameters\b|_rclpy_pybind11")
    package = Path(__file__).resolve().parents[1] / "weedseg_ros"
    found = [f"{path.relative_to(package)}:{n}" for path in sorted(package.rglob("*.py"))
             for n, line in enumerate(path.read_text().splitlines(), 1) if private.search(line)]
    assert found == []


def test_drop_reasons():
    assert drop_reason(StampError("x")) == "bad_stamp"
    assert drop_reason(PointCloudFormatError("x")) == "malformed_cloud"
    assert drop_reason(InputRejected("size_mismatch", "x")) == "size_mismatch"


def test_guarded_callback_counts_and_diagnostics_published(context):
    node = WeedsegNode(
        "guarded",
        context=context,
        parameter_overrides=[Parameter("diagnostics.period", value=0.2), Parameter("diagnostics.stale_after", value=100.0)],
    )
    listener = rclpy.node.Node("diag_listener", context=context)
    handled: list[str] = []

    def handle(msg: String) -> None:
        if msg.data == "bad":
            raise StampError("stamp is zero")
        if msg.data == "bug":
            raise KeyError("oops")
        handled.append(msg.data)

    callback = node.guarded("/in", handle)
    statuses: list[DiagnosticStatus] = []
    listener.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(m.status), 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(listener)
    try:
        for data in ("good", "bad", "bug", "bad", "good"):
            callback(String(data=data))
        assert handled == ["good", "good"]
        assert node.diagnostics.drops_total == {"bad_stamp": 2, "internal_error": 1}
        assert node.diagnostics.processed_total == 2
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not any(s.name.endswith("/guarded") for s in statuses):
            executor.spin_once(timeout_sec=0.1)
        mine = [s for s in statuses if s.name.endswith("/guarded")]
        assert mine, "no /diagnostics status from the node"
        first = mine[0]
        assert first.level == DiagnosticStatus.ERROR  # an internal error happened in the period
        values = {kv.key: kv.value for kv in first.values}
        assert values["drops bad_stamp"] == "2"
        assert values["drops internal_error"] == "1"
        assert "rate /in [Hz]" in values
        assert "processing time max [ms]" in values
        # Next period without drops is OK again.
        callback(String(data="good"))
        count = len(mine)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len([s for s in statuses if s.name.endswith("/guarded")]) <= count:
            executor.spin_once(timeout_sec=0.1)
        latest = [s for s in statuses if s.name.endswith("/guarded")][-1]
        assert latest.level == DiagnosticStatus.OK
    finally:
        executor.shutdown()
        node.destroy_node()
        listener.destroy_node()


def test_unmatched_inputs_are_counted_without_a_warning(context):
    node = WeedsegNode("unmatched", context=context, parameter_overrides=[Parameter("diagnostics.stale_after", value=100.0)])
    try:
        node.diagnostics.processed(0.001)
        for _ in range(20):  # a 30 Hz camera's images passed over for a 10 Hz lidar
            node.diagnostics.unmatched("sync_superseded", "image not matched")
        status = node.diagnostics.status()
        assert status.level == DiagnosticStatus.OK and status.message == "ok"
        values = {kv.key: kv.value for kv in status.values}
        assert values["unmatched sync_superseded"] == "20" and values["dropped since start"] == "0"
        assert node.diagnostics.unmatched_total == {"sync_superseded": 20} and node.diagnostics.drops_total == {}
    finally:
        node.destroy_node()


def test_publishing_on_a_destroyed_publisher_while_stopping_is_no_internal_error(context):
    node = WeedsegNode("stopping", context=context)
    publisher = node.create_publisher(String, "/out", 10)
    callback = node.guarded("/in", lambda msg: node.publish(publisher, msg))
    diagnostics = node.diagnostics
    node.destroy_node()  # teardown while a callback may still run
    callback(String(data="late"))
    assert diagnostics.drops_total == {} and diagnostics.processed_total == 0
    # A publisher destroyed while the node lives on is a bug, and said so.
    alive = WeedsegNode("alive", context=context)
    try:
        publisher = alive.create_publisher(String, "/out", 10)
        callback = alive.guarded("/in", lambda msg: alive.publish(publisher, msg))
        alive.destroy_publisher(publisher)
        callback(String(data="lost"))
        assert alive.diagnostics.drops_total == {"internal_error": 1}
    finally:
        alive.destroy_node()


def test_stale_input_warns(context):
    node = WeedsegNode("stale", context=context, parameter_overrides=[Parameter("diagnostics.stale_after", value=0.1)])
    try:
        node.diagnostics.expect_input("/odom")
        time.sleep(0.15)
        status = node.diagnostics.status()
        assert status.level == DiagnosticStatus.WARN
        assert "/odom" in status.message
    finally:
        node.destroy_node()


def test_run_nodes_start_up_failure_exits_non_zero(capsys):
    def failing():
        raise ConfigError("parameter 'model_path': file not found")

    assert run_nodes([failing], args=[], program="sample") == 1
    assert "sample: start-up failed: parameter 'model_path'" in capsys.readouterr().err
    assert not rclpy.ok()


def test_run_nodes_clean_shutdown(capfd):
    def factory():
        node = WeedsegNode("stopper")
        node.subscribe(String, "/in", lambda msg: None, node.sensor_qos())
        node.create_publisher(String, "/out", 10)
        node.create_timer(0.05, lambda: rclpy.try_shutdown())
        return node

    assert run_nodes([factory], args=["stopper", "--ros-args", "-r", "/in:=/remapped"]) == 0
    assert not rclpy.ok()
    assert "ready: subscribed to /remapped; publishing /out" in capfd.readouterr().err


def test_run_nodes_unparsable_parameter_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("x: [\n")
    assert run_nodes([lambda: WeedsegNode("never")], args=["prog", "--ros-args", "--params-file", str(bad)], program="sample") == 1
    assert "sample: start-up failed" in capsys.readouterr().err


def test_run_nodes_help_and_unknown_arguments(capsys):
    def never():
        raise AssertionError("no node may be built for --help")

    assert run_nodes([never], args=["sample", "--help"], program="sample", description="A sample node.") == 0
    out = capsys.readouterr().out
    assert "usage: sample" in out and "A sample node." in out and "--params-file" in out
    assert run_nodes([never], args=["sample", "--bogus"], program="sample") == 2
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err
    assert not rclpy.ok()


def test_drops_and_events_are_counted_every_time_and_logged_once_per_reason_and_throttle_period(context):
    from weedseg_ros.nodes.diagnostics import DiagnosticsConfig, NodeDiagnostics

    node = make_node(context, "throttled")
    try:
        diagnostics = NodeDiagnostics(node, DiagnosticsConfig(log_throttle=3600.0))
        lines = []

        class Recorder:
            def warning(self, text):
                lines.append(text)

        diagnostics._logger = lambda reason: Recorder()
        for _ in range(50):
            diagnostics.drop("malformed_cloud", "bad")
            diagnostics.drop("wrong_frame", "bad")
            diagnostics.event("clock_jump", "jumped")
        assert diagnostics.drops_total == {"malformed_cloud": 50, "wrong_frame": 50}
        assert [line.split(" ")[1] for line in lines[:2]] == ["(malformed_cloud,", "(wrong_frame,"]
        assert len(lines) == 3  # one line per reason within the throttle period
        diagnostics._config = DiagnosticsConfig(log_throttle=0.0)
        diagnostics.drop("malformed_cloud", "bad")
        assert len(lines) == 4 and "51 so far" in lines[-1]
    finally:
        node.destroy_node()
