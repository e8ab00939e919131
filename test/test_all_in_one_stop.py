"""weedseg_all's stop on Ctrl-C: what runs in other threads when the main thread gets the ``KeyboardInterrupt``.

* A node's callback running in its executor thread: the nodes must not be destroyed (nor the process
  finalised) under it; the stop waits for it.
* rclpy's signal thread: on SIGINT it triggers every executor's signal guard condition, then shuts the context
  down.  The executors must not be shut down before (``executor.shutdown()`` unregisters its guard condition
  from the list that thread walks: a segfault in it).  The child registers 20000 more such guard conditions (idle
  executors), so that the walk takes long enough to see the order.

The child process (this file with ``--child MODE``) runs two nodes on :class:`PerNodeExecutors` through
``run_nodes``; the test signals it and reads what it printed.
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
EXTRA_GUARD_CONDITIONS = 20000


def _child(mode: str) -> int:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from weedseg_ros.nodes.all_in_one import PerNodeExecutors
    from weedseg_ros.nodes.run import run_nodes

    idle_executors: list[SingleThreadedExecutor] = []

    class Probe(Node):
        def __init__(self, name: str, slow: bool) -> None:
            super().__init__(name)
            self.create_timer(0.05, self.work if slow else self.tick)
            self.ticked = False

        def tick(self) -> None:
            if not self.ticked:
                self.ticked = True
                print("spinning", flush=True)

        def work(self) -> None:
            print("callback started", flush=True)
            time.sleep(CALLBACK_S)
            print("callback finished", flush=True)

        def destroy_node(self) -> None:
            print(f"destroying {self.get_name()}", flush=True)
            super().destroy_node()

    class Executors(PerNodeExecutors):
        reported = False

        def shutdown(self) -> None:
            if not self.reported:
                self.reported = True
                print(f"executors shut down, context ok: {self.context.ok()}", flush=True)
            super().shutdown()

    def first() -> Probe:
        if mode == "signal-thread":
            idle_executors.extend(SingleThreadedExecutor() for _ in range(EXTRA_GUARD_CONDITIONS))
        return Probe("stop_probe_first", mode == "callback")

    # the first node's thread is the one weedseg_all's main thread waits for while Ctrl-C comes
    code = run_nodes([first, lambda: Probe("stop_probe_second", False)],
                     args=["stop_probe"], executor_factory=Executors, program="stop_probe")
    print(f"returned {code}", flush=True)
    if idle_executors:  # unregistering 20000 guard conditions one by one takes long: the check is done
        os._exit(code)
    return code


def _stop(mode: str, sigints: int, ready: str) -> list[str]:
    """Start the child, wait for its line ``ready``, Ctrl-C it ``sigints`` times; its return code and lines."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
               PYTHONFAULTHANDLER="1")
    process = subprocess.Popen([sys.executable, __file__, "--child", mode], stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, env=env)
    lines: list[str] = []
    try:
        for line in process.stdout:
            lines.append(line.rstrip())
            if line.startswith(ready):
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
    assert process.returncode == 0 and "returned 0" in lines, "\n".join(lines)
    return lines


@pytest.mark.parametrize("sigints", [1, 2], ids=["ctrl-c", "ctrl-c-twice"])
def test_ctrl_c_waits_for_the_running_callback_before_destroying_the_nodes(sigints: int):
    lines = _stop("callback", sigints, "callback started")
    text = "\n".join(lines)
    assert "callback finished" in lines, text
    finished = lines.index("callback finished")
    destroyed = [i for i, line in enumerate(lines) if line.startswith("destroying")]
    assert len(destroyed) == 2 and min(destroyed) > finished, text


def test_ctrl_c_shuts_the_executors_down_after_rclpys_signal_thread():
    lines = _stop("signal-thread", 1, "spinning")
    assert [line for line in lines if line.startswith("executors shut down")] == \
        ["executors shut down, context ok: False"], "\n".join(lines)


if __name__ == "__main__" and sys.argv[1:2] == ["--child"]:
    sys.exit(_child(sys.argv[2]))
