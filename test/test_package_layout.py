"""The package as a ROS 2 user gets it: colcon build layout, ament index, console scripts, metadata."""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


def console_scripts() -> list[tuple[str, str]]:
    """(name, 'module:function') pairs declared in setup.py, read without executing it."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "CONSOLE_SCRIPTS" for t in node.targets):
            entries = ast.literal_eval(node.value)
            return [tuple(part.strip() for part in e.split("=")) for e in entries]
    raise AssertionError("setup.py has no CONSOLE_SCRIPTS list")


def test_package_xml_is_format3_ament_python_with_version_of_record():
    root = ET.parse(REPO / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "weedseg_ros"
    assert root.find("export/build_type").text == "ament_python"
    assert "@" in root.find("maintainer").get("email")
    assert root.findtext("license")
    from weedseg_ros import __version__

    assert root.findtext("version") == __version__
    deps = {e.text for e in root.findall("exec_depend")}
    for key in ("rclpy", "sensor_msgs", "nav_msgs", "diagnostic_msgs", "python3-numpy", "python3-scipy",
                "python3-sklearn", "python3-opencv"):
        assert key in deps
    assert "python3-pytest" in {e.text for e in root.findall("test_depend")}


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    text = (REPO / "setup.cfg").read_text()
    assert re.search(r"\[develop\]\s*\nscript_dir=\$base/lib/weedseg_ros", text)
    assert re.search(r"\[install\]\s*\ninstall_scripts=\$base/lib/weedseg_ros", text)


def test_every_console_script_target_exists():
    import importlib

    for name, target in console_scripts():
        module_name, func = target.split(":")
        module = importlib.import_module(module_name)
        assert callable(getattr(module, func)), f"{name} -> {target} is not callable"


def test_umbrella_cli_help_and_version():
    out = subprocess.run([sys.executable, "-m", "weedseg_ros.tools.cli", "--version"], capture_output=True,
                         text=True, check=True).stdout
    from weedseg_ros import __version__

    assert out.strip() == f"weedseg_ros {__version__}"
    out = subprocess.run([sys.executable, "-m", "weedseg_ros.tools.cli", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for sub in ("simulate", "replay", "train", "demo"):
        assert sub in out
    bad = subprocess.run([sys.executable, "-m", "weedseg_ros.tools.cli", "no-such-thing"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "unknown subcommand" in bad.stderr


def test_bag_tools_without_rosbags_say_what_to_install():
    """On the robot rosbags comes from pip (no rosdep key): without it a bag tool prints one line, no traceback."""
    code = ("import sys; sys.modules['rosbags'] = None; from weedseg_ros.tools.cli import main; "
            "sys.exit(main(['replay', 'some_bag']))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                            env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("weedseg_ros replay: error: the bag tools need rosbags (")
    assert lines[0].endswith("python3 -m pip install --user --break-system-packages rosbags==0.11.9")


@pytest.mark.parametrize("script", ["replay", "record"])
def test_standalone_bag_scripts_without_rosbags_say_what_to_install(script):
    """``ros2 run weedseg_ros replay`` runs the console script of setup.py: the same one line as the umbrella."""
    entry = dict(console_scripts())[script]
    module, function = entry.split(":")
    code = (f"import sys; sys.modules['rosbags'] = None; from {module} import {function}; "
            f"sys.exit({function}(['some_bag']))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                            env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{script}: error: the bag tools need rosbags ("), result.stderr


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory) -> Path:
    """Build the package with colcon into a fresh workspace, exactly as on a robot."""
    colcon = VENV_BIN / "colcon"
    if not colcon.exists():
        pytest.fail("colcon is not installed in the test environment (requirements.txt installs it)")
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "weedseg_ros"
    ignore = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "__pycache__", "*.egg-info",
                                    "demo_out", ".pytest_cache", ".hypothesis", "docs")
    shutil.copytree(REPO, src, ignore=ignore)
    env = dict(os.environ, PATH=f"{VENV_BIN}:{os.environ['PATH']}")
    result = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=ws, env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return ws / "install"


def test_colcon_layout_has_every_executable_and_share_file(colcon_install: Path):
    lib = colcon_install / "weedseg_ros" / "lib" / "weedseg_ros"
    share = colcon_install / "weedseg_ros" / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "weedseg_ros").is_file()
    assert (share / "weedseg_ros" / "package.xml").is_file()
    for cfg in [*(REPO / "config").glob("*.yaml"), *(REPO / "config").glob("*.xml")]:
        assert (share / "weedseg_ros" / "config" / cfg.name).is_file()
    for launch_file in (REPO / "launch").glob("*.launch.py"):
        assert (share / "weedseg_ros" / "launch" / launch_file.name).is_file()
    for name, _ in console_scripts():
        assert (lib / name).is_file(), f"ros2 run weedseg_ros {name} would not find {lib / name}"


def test_installed_executables_answer_help(colcon_install: Path):
    lib = colcon_install / "weedseg_ros" / "lib" / "weedseg_ros"
    for name, _ in console_scripts():
        script = f"source {colcon_install}/setup.bash && {lib / name} --help"
        result = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, f"{name} --help failed: {result.stderr[-2000:]}"
        assert "usage" in (result.stdout + result.stderr).lower(), f"{name} --help printed no usage"


def test_share_directory_found_through_ament_index_after_sourcing(colcon_install: Path):
    script = (f"source {colcon_install}/setup.bash && {sys.executable} -c "
              "\"from ament_index_python.packages import get_package_share_directory as g; "
              "print(g('weedseg_ros'))\"")
    result = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()) == colcon_install / "weedseg_ros" / "share" / "weedseg_ros"
