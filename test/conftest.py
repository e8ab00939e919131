"""Test-session settings: DDS stays on loopback, in a domain of its own, whoever runs pytest; the rclpy
``context`` fixture of the node tests."""

from __future__ import annotations

import atexit
import os
import random
import shutil
import tempfile

import pytest

try:  # property tests keep no example database in the repository (no state carried between runs)
    from hypothesis import settings

    settings.register_profile("weedseg", database=None, deadline=None)  # deadline: the machines are shared
    settings.load_profile("weedseg")
except ImportError:  # the non-ROS subset on the robot's stack may run without hypothesis
    pass

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(random.Random(os.getpid()).randint(5, 95)))
if "ROS_LOG_DIR" not in os.environ:  # rcl's log files (also of node subprocesses) go away with the session
    os.environ["ROS_LOG_DIR"] = tempfile.mkdtemp(prefix="weedseg-test-ros-log-")
    atexit.register(shutil.rmtree, os.environ["ROS_LOG_DIR"], True)


@pytest.fixture(scope="module")
def context():
    """An initialised rclpy context of its own for each test module (shut down after its last test)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)
