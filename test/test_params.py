"""weedseg_ros/params.py: parameter files read as rcl reads them and the user errors rcl lets pass, each case
checked against a real rclpy node."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from rclpy.node import Node

from weedseg_ros.errors import ConfigError
from weedseg_ros.tools.runner import GraphParameters

P = "  ros__parameters:\n"
CASES = {
    # slots: ordered by first appearance over all files; a repeated key merges into its slot
    "repeated /** in one file merges": (["/**:\n" + P + "    a: 1\n    b: 1\n/**/colouriser:\n" + P + "    a: 5\n"
                                         "/**:\n" + P + "    a: 2\n"], "/"),
    "a later /** loses to an earlier node slot": (["/**/colouriser:\n" + P + "    a: 2\n/**:\n" + P + "    a: 1\n",
                                                   "/**/colouriser:\n" + P + "    a: 3\n/**:\n" + P + "    a: 4\n"], "/"),
    "names as written are slots": (["colouriser:\n" + P + "    a: 2\n/**:\n" + P + "    a: 1\n/colouriser:\n" + P
                                    + "    a: 3\n"], "/"),
    "nested names": (["/**:\n  colouriser:\n" + "  " + P + "      a: 2\nrobot1/:\n  colouriser:\n  " + P
                      + "      b: 3\n/**/:\n  colouriser:\n  " + P + "      c: 4\n"], "/robot1"),
    "nested and flat: the same slot": (["/**/colouriser:\n" + P + "    a: 2\n/**:\n" + P + "    a: 1\n",
                                        "/**:\n  colouriser:\n  " + P + "      a: 3\n"], "/"),
    "repeated nested parameter maps merge": (["/**:\n" + P + "    sync:\n      x: 1.0\n      y: 1.0\n"
                                              "    sync:\n      x: 2.0\n"], "/"),
    # scalars as rcl types them
    "scalars": (["/**:\n" + P + "    e: 1e-3\n    f: 2E+5\n    i: 0x10\n    s: '5'\n    b: true\n    inf: .inf\n"], "/"),
    # files rcl refuses as a whole, for a user error
    "scalar section": (["/**: 3\n"], "/"),
    "mixed list": (["/**:\n" + P + "    a: [0.3, 0, 0.6]\n"], "/"),
    "bad name": (["/**/pose-corrector:\n" + P + "    a: 1\n"], "/"),
    "trailing slash on a leaf": (["/**/colouriser/:\n" + P + "    a: 1\n"], "/"),
}


def _write(tmp_path: Path, texts: list[str]) -> list[str]:
    files = []
    for i, text in enumerate(texts):
        path = tmp_path / f"f{i}.yaml"
        path.write_text(text)
        files.append(str(path))
    return files


@pytest.mark.parametrize("case", sorted(CASES))
def test_parameter_files_are_read_as_rclpy_reads_them(context, tmp_path, case):
    texts, namespace = CASES[case]
    files = _write(tmp_path, texts)
    cli = ["--ros-args", "-r", f"__ns:={namespace}"] + [arg for f in files for arg in ("--params-file", f)]
    try:
        node = Node("colouriser", context=context, cli_args=cli, automatically_declare_parameters_from_overrides=True)
    except RuntimeError as err:  # rcl refuses the file: the offline tools must refuse it too
        assert "params file" in str(err)
        with pytest.raises(ConfigError, match="rcl refuses"):
            GraphParameters.from_files(files, namespace=namespace)
        return
    try:
        online = {key: p.value for key, p in ((n, node.get_parameter(n)) for n in node.list_parameters([], 0).names)
                  if key not in ("use_sim_time", "start_type_description_service")}
    finally:
        node.destroy_node()
    assert online, "the case sets nothing: it could not fail"
    assert dict(GraphParameters.from_files(files, namespace=namespace).node("colouriser")) == online


@pytest.mark.parametrize(("first", "later", "kept"), [("1", "1.5", 1), ("[1, 2]", "[1.5, 2.5]", [1, 2]), ("true", "2", True),
                                                     ("2", "x", 2)])
def test_a_later_value_of_another_type_is_refused_offline_as_rcl_ignores_it(context, tmp_path, first, later, kept):
    """rcl keeps one value per type and rclpy reads bool > int > double > string: the robot silently keeps the
    first value.  Offline tools must not run with the later one: they refuse, naming the file and the fix."""
    files = _write(tmp_path, [f"/**:\n{P}    a: {first}\n", f"/**/colouriser:\n{P}    b: 1.0\n/**:\n{P}    a: {later}\n"])
    node = Node("colouriser", context=context, cli_args=["--ros-args", *[a for f in files for a in ("--params-file", f)]],
                           automatically_declare_parameters_from_overrides=True)
    try:
        assert node.get_parameter("a").value == kept
    finally:
        node.destroy_node()
    with pytest.raises(ConfigError, match=r"f1\.yaml: /\*\* a is written as .* rcl keeps the .* silently ignores it"):
        GraphParameters.from_files(files)
    others = tmp_path / "others"  # the same change in another node's section of a shared robot file: not ours
    others.mkdir()
    shared = _write(others, [f"nav_node:\n{P}    a: {first}\n", f"nav_node:\n{P}    a: {later}\n"])
    assert GraphParameters.from_files(shared).node("colouriser") == {}
    again = tmp_path / "again"
    again.mkdir()
    same_type = _write(again, [f"/**:\n{P}    a: {first}\n"])
    assert GraphParameters.from_files([files[0], *same_type]).node("colouriser")["a"] == kept  # the same type again is fine


def test_nodes_refuse_at_start_up_what_rcl_would_silently_ignore_or_refuse(tmp_path):
    """A node given files where a later calibration has another type would run on the earlier one; a mixed
    list makes rcl fail with a parser message: both stop the node with the offline tools' message and fix."""
    import os
    import subprocess
    import sys

    ints, late, mixed = _write(tmp_path, [f"/**:\n{P}    lidar_to_base: [0, 0, 1, 0, 0, 0]\n",
                                          f"/**:\n{P}    lidar_to_base: [0.55, 0.0, 1.15, 0.0, 0.61, 0.0]\n",
                                          f"/**:\n{P}    lidar_to_base: [0.3, 0, 0.6, 0.0, 0.0, 0.0]\n"])
    repo = Path(__file__).resolve().parents[1]
    for files, expected in (([ints, late], "rcl keeps the int[] and silently ignores it"), ([mixed], "mixed types")):
        cmd = [sys.executable, "-m", "weedseg_ros.nodes.pose_corrector", "--ros-args",
               *[a for f in files for a in ("--params-file", f)]]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(repo)))
        assert result.returncode == 1 and "pose_corrector: start-up failed:" in result.stderr, result.stderr
        assert expected in result.stderr and "decimal point" in result.stderr


def test_a_section_that_misses_the_namespaced_node_is_said_at_start_up(context, tmp_path):
    from weedseg_ros.params import ParameterFiles
    from weedseg_ros.tools.graph import NodeProcesses

    bare, anywhere = _write(tmp_path, [f"pose_corrector:\n{P}    nominal_height: 0.2\nother_node:\n{P}    x: 1\n",
                                       f"/**/pose_corrector:\n{P}    nominal_height: 0.2\n"])
    assert ParameterFiles.read([bare]).misplaced({"pose_corrector": "/pose_corrector"}) == []
    assert ParameterFiles.read([anywhere]).misplaced({"pose_corrector": "/robot1/pose_corrector"}) == []
    (name, message), = ParameterFiles.read([bare]).misplaced({"pose_corrector": "/robot1/pose_corrector"})
    assert name == "pose_corrector" and "/**/pose_corrector" in message and bare in message

    listener = Node("misplaced_listener", context=context)
    try:
        with NodeProcesses(["pose_corrector"], [bare], ros_arguments=["-r", "__ns:=/robot1"]) as nodes:
            nodes.wait_ready(listener, timeout_s=60)
            deadline = time.monotonic() + 20
            while "ready:" not in nodes.log("pose_corrector") and time.monotonic() < deadline:
                time.sleep(0.1)  # the log line comes just after the node joined the graph
            log = nodes.log("pose_corrector")
    finally:
        listener.destroy_node()
    assert "section 'pose_corrector' of" in log and "does not apply to this node (/robot1/pose_corrector)" in log, log


def test_a_type_change_in_another_nodes_section_does_not_stop_ours(context, tmp_path):
    """A robot-wide file serves other nodes too: what rcl keeps for them is not this node's business."""
    from weedseg_ros.tools.graph import NodeProcesses

    files = _write(tmp_path, [f"nav_node:\n{P}    a: 1\n", f"nav_node:\n{P}    a: 1.5\n"])
    listener = Node("shared_file_listener", context=context)
    try:
        with NodeProcesses(["pose_corrector"], files) as nodes:
            nodes.wait_ready(listener, timeout_s=60)
            assert not nodes.exited()
    finally:
        listener.destroy_node()
