"""The robot installs what it runs: the on-robot nodes import no simulator, tool, bag or desktop library.

Each module of ``weedseg_ros.nodes`` is imported alone in a fresh interpreter, and what it pulled into
``sys.modules`` is checked: not ``weedseg_ros.sim`` / ``weedseg_ros.tools`` / ``weedseg_ros.bag`` (the bag
package needs rosbags, which has no rosdep key), and none of open3d, scikit-learn, matplotlib, rosbags,
joblib.  The core (``weedseg_ros.core``) never imports rclpy.
"""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import weedseg_ros.core
import weedseg_ros.nodes

REPO = Path(__file__).resolve().parents[1]
#: Packages of the repository the nodes must not import (the desktop side: simulator, tools, recordings).
FORBIDDEN_OWN = ("weedseg_ros.sim", "weedseg_ros.tools", "weedseg_ros.bag")
#: Third-party top-level packages a robot does not install for the nodes.
FORBIDDEN_THIRD_PARTY = ("open3d", "sklearn", "matplotlib", "rosbags", "joblib")

NODE_MODULES = sorted(f"weedseg_ros.nodes.{m.name}" for m in pkgutil.iter_modules(weedseg_ros.nodes.__path__))
CORE_MODULES = sorted(m.name for m in pkgutil.walk_packages(weedseg_ros.core.__path__, "weedseg_ros.core."))

_PROBE = ("import importlib, json, sys\nfor name in sys.argv[1:]: importlib.import_module(name)\n"
          "print(json.dumps(sorted(sys.modules)))")


def imported_by(*modules: str) -> list[str]:
    """Every module in ``sys.modules`` after importing ``modules`` (alone) in a new interpreter."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", _PROBE, *modules], capture_output=True, text=True, env=env,
                          cwd=REPO, timeout=120, check=False)
    assert done.returncode == 0, f"importing {modules} failed:\n{done.stderr}"
    return json.loads(done.stdout.strip().splitlines()[-1])


def forbidden(modules: list[str], own: tuple[str, ...], third_party: tuple[str, ...]) -> list[str]:
    return [name for name in modules
            if any(name == p or name.startswith(p + ".") for p in own) or name.split(".")[0] in third_party]


def test_the_node_modules_are_found() -> None:
    assert {"weedseg_ros.nodes.pose_corrector", "weedseg_ros.nodes.classifier",
            "weedseg_ros.nodes.all_in_one"} <= set(NODE_MODULES)


@pytest.mark.parametrize("module", NODE_MODULES)
def test_a_node_module_imports_nothing_of_the_desktop_side(module: str) -> None:
    bad = forbidden(imported_by(module), FORBIDDEN_OWN, FORBIDDEN_THIRD_PARTY)
    assert not bad, f"{module} imports {bad}: the robot would need the simulator / tools / bag side to run it"


def test_the_core_imports_no_rclpy_and_no_desktop_library() -> None:
    bad = forbidden(imported_by(*CORE_MODULES), ("weedseg_ros.nodes", *FORBIDDEN_OWN), ("rclpy", *FORBIDDEN_THIRD_PARTY))
    assert not bad, f"the core imports {bad}"
