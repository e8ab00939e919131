"""The parameter file, the launch file and weedseg_all: every YAML key declared with its type, the whole graph
in one process from lidar/odometry/camera messages to the classified cloud."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import rclpy
import yaml
from rcl_interfaces.msg import ParameterType
from sensor_msgs.msg import PointCloud2

from test_node_colouriser import CAMERA, R_BASE_CAM, image, odometry
from test_node_harness import Harness
from test_node_pose_corrector import ground_cloud
from weedseg_ros.core.classifier import KMeansClassifier
from weedseg_ros.core.features import FeatureConfig, FeatureExtractor, feature_config_to_dict
from weedseg_ros.core.labels import CROP, SOIL, UNKNOWN
from weedseg_ros.core.model_file import TrainedModel, save_model
from weedseg_ros.core.transforms import rpy_from_rotation
from weedseg_ros.msgs.camera_info import model_to_camera_info
from weedseg_ros.msgs.pointcloud2 import array_to_cloud, cloud_to_array
from weedseg_ros.nodes.all_in_one import NODE_CLASSES, node_factories

REPO = Path(__file__).resolve().parents[1]
PARAMS = REPO / "config" / "weedseg.yaml"
ADVANCED = REPO / "config" / "advanced.yaml"
LAUNCH = REPO / "launch" / "weedseg.launch.py"
EXECUTABLES = ["pose_corrector", "scan_integrator", "colouriser", "feature_extractor", "classifier", "plant_mapper"]
BUILTIN = {"use_sim_time", "start_type_description_service"}
T0 = 1_700_000_000_000_000_000
MS = 1_000_000

class _NoAliases(yaml.SafeDumper):
    """rcl's YAML parser refuses anchors/aliases."""

    def ignore_aliases(self, data):
        return True


_PY_TYPES = {
    ParameterType.PARAMETER_BOOL: bool,
    ParameterType.PARAMETER_INTEGER: int,
    ParameterType.PARAMETER_DOUBLE: float,
    ParameterType.PARAMETER_STRING: str,
}
_ARRAY_ELEMENT = {
    ParameterType.PARAMETER_BOOL_ARRAY: bool,
    ParameterType.PARAMETER_INTEGER_ARRAY: int,
    ParameterType.PARAMETER_DOUBLE_ARRAY: float,
    ParameterType.PARAMETER_STRING_ARRAY: str,
}


def model_for(groups: list[str], tmp_path: Path, centres: np.ndarray | None = None, classes=(SOIL, CROP),
              **settings) -> str:
    """A model file over the features of ``groups`` (and the other FeatureConfig ``settings``), recorded in it."""
    config = FeatureConfig(groups=tuple(groups), **settings)
    names = FeatureExtractor(config).feature_names
    if centres is None:
        centres = np.stack([np.zeros(len(names)), np.ones(len(names))])
    model = TrainedModel(KMeansClassifier(centres, np.array(classes)), names, feature_config_to_dict(config))
    return str(save_model(tmp_path / "model.npz", model))


def test_parameter_files_hold_every_parameter_with_its_type(context, tmp_path):
    """Each node given both files declares exactly its own entries and the /** ones it uses, with the files'
    types and values; nothing in them is unknown to the node that reads it."""
    files = [yaml.safe_load(path.read_text()) for path in (PARAMS, ADVANCED)]
    for sections in files:
        assert list(sections) == [f"/**/{name}" for name in EXECUTABLES] + ["/**"]  # every namespace (__ns)
    shared = {**files[0]["/**"]["ros__parameters"], **files[1]["/**"]["ros__parameters"]}
    model = model_for(list(FeatureConfig().groups), tmp_path)
    declared_somewhere = set()
    for cls, name in zip(NODE_CLASSES, EXECUTABLES):
        own = {**files[0][f"/**/{name}"]["ros__parameters"], **files[1][f"/**/{name}"]["ros__parameters"]}
        cli = ["--ros-args", "--params-file", str(PARAMS), "--params-file", str(ADVANCED)]
        if name in ("feature_extractor", "classifier"):
            cli += ["-p", f"model_path:={model}"]
        node = cls(context=context, cli_args=cli)
        try:
            assert node.get_name() == name
            assert node.unknown_parameters() == [], f"{name}: keys in the files no node declares"
            declared = {p for p in node.list_parameters([], 0).names if p not in BUILTIN}
            declared_somewhere |= declared
            values = {**{k: v for k, v in shared.items() if k in declared},
                      **{k: v for k, v in own.items() if k not in node.TRAINING_ONLY}}
            assert declared == set(values), f"{name}: declared but in no file: {sorted(declared - set(values))}"
            for key, value in values.items():
                descriptor = node.describe_parameter(key)
                if descriptor.type in _PY_TYPES:
                    expected = _PY_TYPES[descriptor.type]
                    assert type(value) is expected, f"{name}.{key}: YAML {value!r} is not a {expected.__name__}"
                else:
                    element = _ARRAY_ELEMENT[descriptor.type]
                    assert isinstance(value, list) and value, f"{name}.{key}: arrays must be non-empty lists"
                    assert all(type(v) is element for v in value), f"{name}.{key}: {value!r} is not a {element.__name__} array"
                if key != "model_path":
                    loaded = node.get_parameter(key).value
                    assert (list(loaded) if isinstance(value, list) else loaded) == value, f"{name}.{key}"
        finally:
            node.destroy_node()
    assert set(shared) <= declared_somewhere


def _launch_nodes() -> tuple[list[dict], list[str]]:
    """The launch file's Node(...) keyword arguments and declared arguments, from ``generate_launch_description``
    run against recording stand-ins for ``launch`` / ``launch_ros`` (not installable here)."""
    import importlib.util
    import types

    made: list[dict] = []
    declared: list[str] = []
    stubs = {name: types.ModuleType(name) for name in
             ("launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions")}
    stubs["launch"].LaunchDescription = lambda entities: entities
    stubs["launch.actions"].DeclareLaunchArgument = lambda name, **kw: declared.append(name) or ("arg", name)
    stubs["launch.substitutions"].LaunchConfiguration = lambda name: ("config", name)
    stubs["launch_ros.actions"].Node = lambda **kw: made.append(kw) or ("node", kw["name"])
    saved = {name: sys.modules.get(name) for name in stubs}
    sys.modules.update(stubs)
    try:
        spec = importlib.util.spec_from_file_location("weedseg_launch", LAUNCH)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        import ament_index_python.packages as ament

        original = ament.get_package_share_directory
        module.get_package_share_directory = lambda package: str(REPO)
        try:
            module.generate_launch_description()
        finally:
            ament.get_package_share_directory = original
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous
    return made, declared


def test_launch_file_lists_the_graphs_nodes_with_the_parameter_file():
    from weedseg_ros.graph import NODE_NAMES

    assert list(NODE_NAMES) == EXECUTABLES
    nodes, declared = _launch_nodes()
    assert [k["executable"] for k in nodes] == EXECUTABLES
    assert [k["name"] for k in nodes] == EXECUTABLES
    assert all(k["package"] == "weedseg_ros" for k in nodes)
    assert all(k["parameters"] == [("config", "params_file")] for k in nodes)
    assert all(k["namespace"] == ("config", "namespace") for k in nodes)  # launch argument
    assert declared == ["params_file", "namespace"]
    assert "weedseg.yaml" in LAUNCH.read_text()
    setup = (REPO / "setup.py").read_text()
    for exe in EXECUTABLES:
        assert f'"{exe} = weedseg_ros.nodes.{exe}:main"' in setup
    assert '"weedseg_all = weedseg_ros.nodes.all_in_one:main"' in setup


def test_nodes_never_import_open3d_or_sklearn():
    code = (
        "import sys, weedseg_ros.nodes.all_in_one; "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('open3d', 'sklearn')))"
    )
    result = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(REPO)),
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_weedseg_all_refuses_to_start_without_a_model():
    env = dict(os.environ, PYTHONPATH=str(REPO))
    result = subprocess.run(
        [sys.executable, "-m", "weedseg_ros.nodes.all_in_one", "--ros-args", "--params-file", str(PARAMS)],
        env=env, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 1
    assert "weedseg_all: start-up failed" in result.stderr and "model_path" in result.stderr


def test_whole_graph_in_one_process(context, tmp_path):
    sections = yaml.safe_load(PARAMS.read_text())
    camera_to_base = [0.0, 0.0, 0.7, *rpy_from_rotation(R_BASE_CAM)]
    lidar_to_base = [0.0, 0.0, 0.6, 0.0, 0.0, 0.0]
    # Colour features only; a green image: visible points are crop, points outside the image unknown.
    centres = np.array([[0.4, 0.35, 0.25, -0.05, 0.0, 0.0], [0.0, 1.0, 0.0, 2.0, 1.0, 1.0]])
    model = model_for(["colour"], tmp_path, centres, normalisation="none")
    sections["/**"]["ros__parameters"].update(camera_to_base=list(camera_to_base), lidar_to_base=list(lidar_to_base),
                                              **{"diagnostics.period": 0.2})  # once, for the whole graph
    sections["/**/scan_integrator"]["ros__parameters"]["point_time_field"] = ""  # the synthetic scans have no per-point time
    sections["/**/colouriser"]["ros__parameters"]["drop_invalid"] = False  # keep (and flag) points outside the image
    sections["/**/classifier"]["ros__parameters"]["model_path"] = model
    sections["/**/feature_extractor"]["ros__parameters"]["model_path"] = model
    params = tmp_path / "params.yaml"
    params.write_text(yaml.dump(sections, Dumper=_NoAliases))

    nodes = [factory() for factory in node_factories(context=context, cli_args=["--ros-args", "--params-file", str(params)])]
    pose_corrector, scan_integrator, colouriser, _, classifier, plant_mapper = nodes
    harness = Harness(context, *nodes)  # weedseg_all's own threads: test_graph_e2e.py (weedseg_all)
    try:
        classified = harness.collect("/weedseg/classified", PointCloud2)
        plants = harness.collect("/weedseg/plants", PointCloud2)
        odom_pub = harness.publisher("/odom", type(odometry(T0)))
        for i in range(21):
            odom_pub.publish(odometry(T0 + i * 100 * MS))
            assert harness.spin_until(lambda: len(scan_integrator.history) == i + 1 == len(colouriser.history))
        green = image(T0)
        green_pixels = np.zeros((CAMERA.height, CAMERA.width, 3), np.uint8)
        green_pixels[..., 1] = 255
        from weedseg_ros.msgs.image import array_to_image

        for k in range(1, 9):
            stamp = T0 + k * 100 * MS
            lidar = ground_cloud()
            lidar["x"] = np.random.default_rng(k).uniform(-1.0, 3.0, lidar.size)
            harness.deliver(pose_corrector, "/lidar/points", array_to_cloud(lidar, "velodyne", stamp))
            harness.deliver(colouriser, "/camera/image_raw", array_to_image(green_pixels, "rgb8", green.header.frame_id, stamp))
            harness.deliver(colouriser, "/camera/camera_info", model_to_camera_info(CAMERA, "camera_optical", stamp))
        assert harness.spin_until(lambda: len(classified) >= 2, timeout=20.0), {
            n.get_name(): n.diagnostics.drops_total for n in nodes
        }
        cloud = cloud_to_array(classified[-1])
        assert classified[-1].header.frame_id == "odom"
        assert {"x", "y", "z", "rgb", "label", "confidence", "intensity", "ring", "u", "v", "age"} <= set(cloud.dtype.names)
        visible = cloud["visible"] == 1
        assert np.any(visible) and np.any(~visible)
        assert np.all(cloud["label"][visible] == CROP)
        assert np.all(cloud["label"][~visible] == UNKNOWN)
        assert classifier.diagnostics.drops_total.get("internal_error", 0) == 0
        assert harness.spin_until(lambda: len(plants) >= 2)  # the plant mapper maps the classified clouds
        assert plant_mapper.diagnostics.drops_total == {} and plant_mapper.plant_map.n_voxels > 0
        assert all(n.diagnostics.drops_total.get("internal_error", 0) == 0 for n in nodes)
    finally:
        harness.close()


# -- regenerating config/weedseg.yaml ----------------------------------------------------------------------
def _yaml_double(value: float) -> str:
    text = repr(float(value))
    if "e" in text and "." not in text.split("e")[0]:  # 1e-06 is a string to YAML 1.1 readers: write 1.0e-06
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def _yaml_value(value, ptype: int) -> str:
    import json

    if ptype == ParameterType.PARAMETER_DOUBLE:
        return _yaml_double(value)
    if ptype == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return "[" + ", ".join(_yaml_double(v) for v in value) + "]"
    if ptype == ParameterType.PARAMETER_STRING:
        return json.dumps(value)
    if ptype == ParameterType.PARAMETER_STRING_ARRAY:
        return "[" + ", ".join(json.dumps(v) for v in value) + "]"
    if ptype == ParameterType.PARAMETER_BOOL:
        return "true" if value else "false"
    if ptype in (ParameterType.PARAMETER_INTEGER_ARRAY, ParameterType.PARAMETER_BOOL_ARRAY):
        return "[" + ", ".join(str(v).lower() if isinstance(v, bool) else str(v) for v in value) + "]"
    return str(value)


USER_HEADER = [
    "# weedseg_ros parameters a user may need to set; generated from the nodes' declarations (descriptions as",
    "# comments), read at start-up.  '/**/<node>' is that node in any namespace (__ns:=/robot1); '/**' (last) is",
    "# the robot's frames and calibration, QoS and diagnostics, each node reading the ones it uses.  It comes last",
    "# because rcl files '-p name:=value' under '/**' and applies sections in the order they first appear: so a -p",
    "# on the command line wins over every section here.  Expert settings keep their defaults in code and are",
    "# listed in config/advanced.yaml (give it after this file to change one).  Doubles are written with a decimal",
    "# point (rcl refuses a list that mixes 0 and 0.3).",
]
ADVANCED_HEADER = [
    "# weedseg_ros expert settings: algorithm internals, queue sizes, sync and odometry-history internals.  Their",
    "# defaults (written here, generated from the nodes' declarations) suit every robot we know; change one by giving",
    "# this file, or a file of your own with just that entry, after config/weedseg.yaml:",
    "#   --ros-args --params-file config/weedseg.yaml --params-file config/advanced.yaml",
    "# The feature settings at the end are for the training tools only: the nodes take them from the model file.",
]


def _declarations(context, tmp_dir: Path) -> list[tuple[str, list[tuple[str, str, str, bool]]]]:
    """Per node: ``(name, yaml value, comment, advanced)`` of every parameter it declares, in declaration order."""
    from rclpy.parameter import Parameter

    from weedseg_ros.nodes.parameters import advanced_parameters

    model = model_for(list(FeatureConfig().groups), tmp_dir)
    out = []
    for cls, name in zip(NODE_CLASSES, EXECUTABLES):
        overrides = [Parameter("model_path", value=model)] if name in ("feature_extractor", "classifier") else []
        node = cls(context=context, parameter_overrides=overrides)
        try:
            advanced, entries = advanced_parameters(node), []
            for key in node.list_parameters([], 0).names:
                if key in BUILTIN:
                    continue
                descriptor = node.describe_parameter(key)
                value = "" if key == "model_path" else node.get_parameter(key).value
                comment = descriptor.description
                if descriptor.additional_constraints:
                    comment += f" ({descriptor.additional_constraints})"
                entries.append((key, _yaml_value(value, descriptor.type), comment, key in advanced))
            out.append((name, entries))
        finally:
            node.destroy_node()
    return out


def graph_wide(declarations) -> dict[str, tuple[str, str, bool]]:
    """The ``/**`` entries: the calibration and what every node declares, each with its one default."""
    from weedseg_ros.nodes.node import CALIBRATION

    seen: dict[str, list[tuple[str, str, bool]]] = {}
    for _, entries in declarations:
        for key, value, comment, advanced in entries:
            seen.setdefault(key, []).append((value, comment, advanced))
    shared = {key: found for key, found in seen.items() if key in CALIBRATION or len(found) == len(declarations)}
    for key, found in shared.items():
        assert len(set(found)) == 1, f"{key} is declared with {len(set(found))} different defaults: {set(found)}"
    return {key: found[0] for key, found in sorted(shared.items(), key=lambda item: item[0] not in CALIBRATION)}


def render_parameter_files(context, tmp_dir: Path) -> tuple[str, str]:
    """config/weedseg.yaml and config/advanced.yaml as the nodes declare them."""
    declarations = _declarations(context, tmp_dir)
    shared = graph_wide(declarations)
    files = []
    for header, wanted in ((USER_HEADER, False), (ADVANCED_HEADER, True)):
        lines = list(header)
        for name, entries in declarations:
            lines += ["", f"/**/{name}:", "  ros__parameters:"]
            lines += [f"    {key}: {value}  # {comment}" for key, value, comment, advanced in entries
                      if advanced == wanted and key not in shared]
            if wanted and name == "feature_extractor":
                lines += _training_only_feature_settings()
        lines += ["", "/**:", "  ros__parameters:"]  # last: see USER_HEADER
        lines += [f"    {key}: {value}  # {comment}" for key, (value, comment, advanced) in shared.items()
                  if advanced == wanted]
        files.append("\n".join(lines) + "\n")
    return files[0], files[1]


def _training_only_feature_settings() -> list[str]:
    """The FeatureConfig fields with their defaults, for the training tools (the nodes use the model's)."""
    import dataclasses
    import typing

    from weedseg_ros.core.config import param_spec
    from weedseg_ros.nodes.parameters import _descriptor, _parameter_type

    lines = ["    # training only (weedseg_ros train / demo): the feature settings a model is trained with"]
    hints = typing.get_type_hints(FeatureConfig)
    for field in dataclasses.fields(FeatureConfig):
        ptype = _parameter_type(field, hints[field.name])
        descriptor = _descriptor(field.name, ptype, field)
        comment = param_spec(field).description
        if descriptor.additional_constraints:
            comment += f" ({descriptor.additional_constraints})"
        lines.append(f"    {field.name}: {_yaml_value(field.default, ptype.value)}  # {comment}")
    return lines


def test_parameter_files_are_the_rendered_declarations(context, tmp_path):
    user, advanced = render_parameter_files(context, tmp_path)
    hint = "regenerate them with  PYTHONPATH=. .venv/bin/python test/test_node_all_in_one.py --write"
    assert PARAMS.read_text() == user, f"config/weedseg.yaml is stale: {hint}"
    assert ADVANCED.read_text() == advanced, f"config/advanced.yaml is stale: {hint}"


def test_a_value_on_the_command_line_wins_over_the_files(context):
    """rcl files '-p name:=value' under '/**' and applies sections in first-appearance order: the files' '/**'
    sections come last so that the command line still wins over their node sections."""
    from weedseg_ros.nodes.scan_integrator import ScanIntegratorNode

    node = ScanIntegratorNode(context=context, cli_args=[
        "--ros-args", "--params-file", str(PARAMS), "--params-file", str(ADVANCED),
        "-p", "max_scans:=20", "-p", "wait_queue_size:=3", "-p", "odom_frame:=map"])
    try:
        assert (node.integrator_config.max_scans, node.wait_config.wait_queue_size) == (20, 3)
        assert node.frames.odom_frame == "map"
    finally:
        node.destroy_node()


def test_the_users_parameter_file_is_short():
    """The user's file holds what a user may need to set (calibration, sensors, crop window, model, map), in at
    most 60 entries; expert settings are in config/advanced.yaml."""
    sections = yaml.safe_load(PARAMS.read_text())
    entries = sum(len(section["ros__parameters"]) for section in sections.values())
    assert entries <= 60, f"config/weedseg.yaml holds {entries} entries"
    assert "lidar_to_base" in sections["/**"]["ros__parameters"]
    assert not {"iterations", "score_points", "wait_queue_size"} & set(sections["/**/pose_corrector"]["ros__parameters"])


if __name__ == "__main__":
    import tempfile

    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: test_node_all_in_one.py --write   (rewrites config/weedseg.yaml and config/advanced.yaml from "
                 "the node declarations)")
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            user, advanced = render_parameter_files(ctx, Path(tmp))
        PARAMS.write_text(user)
        ADVANCED.write_text(advanced)
    finally:
        rclpy.try_shutdown(context=ctx)
    print(f"wrote {PARAMS} and {ADVANCED}")
