"""benchmarks/_profile.py: py-spy samples of a process, split by where the CPU went."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import _profile  # noqa: E402


def test_samples_are_split_by_the_first_matching_frame(tmp_path):
    raw = tmp_path / "node.txt"
    raw.write_text(
        "spin (rclpy/executors.py:1);handler (weedseg_ros/nodes/x.py:2);process (weedseg_ros/core/ground.py:3) 6\n"
        "spin (rclpy/executors.py:1);publish (weedseg_ros/nodes/node.py:2);Publisher.publish (rclpy/publisher.py:70) 2\n"
        "spin (rclpy/executors.py:1);Executor._take_subscription (rclpy/executors.py:9) 1\n"
        "spin (rclpy/executors.py:1);Executor._take_subscription.<locals>._execute (rclpy/executors.py:9);"
        "status (weedseg_ros/nodes/diagnostics.py:3) 2\n"
        "spin (rclpy/executors.py:1);array_to_cloud (weedseg_ros/msgs/pointcloud2.py:4) 3\n"
        "spin_until_stopped (weedseg_ros/nodes/run.py:7);spin (rclpy/executors.py:1);"
        "_wait_for_ready_callbacks (rclpy/executors.py:5) 4\n"
        "<module> (<frozen runpy>:1) 2\n")
    shares = _profile.split(raw)
    assert shares == pytest.approx({"stage": 0.3, "conversion": 0.15, "publish": 0.1, "take": 0.05, "shell": 0.1,
                                    "executor": 0.2, "other": 0.1})
    assert _profile.split(tmp_path / "missing.txt") == {}


@pytest.mark.skipif(not _profile.available(), reason="py-spy is a development tool, not installed here")
def test_a_process_busy_in_the_core_is_sampled_as_stage(tmp_path):
    busy = ("import numpy as np\n"
            "from weedseg_ros.core.transforms import interpolate_transform\n"
            "A = np.eye(4)\n"
            "while True:\n"
            "    interpolate_transform(A[None], A[None], np.array([0.5]))\n")
    child = subprocess.Popen([sys.executable, "-c", busy], cwd=REPO, env={"PYTHONPATH": str(REPO)})
    try:
        time.sleep(2.0)  # imported and looping
        with _profile.sampled({"busy": child.pid}, tmp_path) as files:
            time.sleep(1.5)
        shares = _profile.split(files["busy"])
    finally:
        child.kill()
        child.wait()
    assert shares["stage"] > 0.5, shares
