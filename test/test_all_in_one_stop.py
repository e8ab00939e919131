"""weedseg_all's stop: Ctrl-C while a node's callback is running in its executor thread.

The nodes must not be destroyed (nor the process finalised) under the running callback: the stop waits for
it.  The child process (this file with ``--child``) runs two nodes on :class:`PerNodeExecutors` through
``run_nodes``, the first with a timer callback that takes ``CALLBACK_S``; the test signals it while the
callback runs and reads the order of what the child printed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CALLBACK_S = 1.5


def _child() -> int:
    from rclpy.node import Node

    from weedseg_ros.nodes.all_in_one import PerNodeExecutors
    from weedseg_ros.nodes.run import run_nodes

    class Probe(Node):
        def __init__(self, name: str, slow: bool) -> None:
            super().__init__(name)
            if slow:
                self.create_timer(0.05, self.work)

        def work(self) -> None:
            print("callback started", flush=True)
            time.sleep(CALLBACK_S)
            print("callback finished", flush=True)

        def destroy_node(self) -> None:
            print(f"destroying {self.get_name()}", flush=True)
            super().destroy_node()

    # the slow node first: weedseg_all's main thread waits for the first executor thread while Ctrl-C comes
    code = run_nodes([lambda: Probe("stop_probe_slow", True), lambda: Probe("stop_probe_idle", False)],
                     args=["stop_probe"], executor_factory=PerNodeExecutors, program="stop_probe")
    print(f"returned {code}", flush=True)
    return code


@pytest.mark.parametrize("sigints", [1, 2], ids=["ctrl-c", "ctrl-c-twice"])
def test_ctrl_c_waits_for_the_running_callback_before_destroying_the_nodes(sigints: int):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
               PYTHONFAULTHANDLER="1")
    process = subprocess.Popen([sys.executable, __file__, "--child"], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    try:
        for line in process.stdout:  # the child's first callback has begun: Ctrl-C (again while it stops)
            lines.append(line.rstrip())
            if line.startswith("callback started"):
                break
        time.sleep(0.3)
        for _ in range(sigints):
            process.send_signal(signal.SIGINT)
            time.sleep(0.3)
        out, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    lines += out.splitlines()
    text = "\n".join(lines)
    assert process.returncode == 0, text
    assert "callback finished" in lines, text
    finished = lines.index("callback finished")
    destroyed = [i for i, line in enumerate(lines) if line.startswith("destroying")]
    assert len(destroyed) == 2 and min(destroyed) > finished, text
    assert "returned 0" in lines, text


if __name__ == "__main__" and sys.argv[1:] == ["--child"]:
    sys.exit(_child())
