"""weedseg_all: every node of the graph (``weedseg_ros.graph.NODES``) in one process, each on its own executor thread.

    weedseg_all --ros-args --params-file config/weedseg.yaml
        -p feature_extractor:model_path:=model.npz -p classifier:model_path:=model.npz   (one line)

(or ``ros2 run weedseg_ros weedseg_all --ros-args --params-file ...``).  Each node keeps its own name, so the
parameter file's sections (``/**/pose_corrector: ros__parameters: ...``) apply exactly as with one process
per node, and the topics are the same DDS topics; ``-r __ns:=/robot1`` namespaces them all.  Threads: every
node has a single-threaded executor of its own, spun in its own thread (:class:`PerNodeExecutors`), so a
node's callbacks run one at a time, in order (its core objects are not thread-safe), while different nodes
run in parallel.  If any node fails to start (bad parameter, bad model file) nothing is spun and the exit
code is 1.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any, Callable

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from weedseg_ros import graph
from weedseg_ros.nodes.node import WeedsegNode
from weedseg_ros.nodes.run import run_nodes, spin_until_stopped, wait_for_signal_shutdown

#: The graph's node classes in data-flow order.
NODE_CLASSES: tuple[type[WeedsegNode], ...] = tuple(graph.resolve(spec.shell) for spec in graph.NODES)


#: How long a stop waits for the executor threads (a callback in progress finishes first).
_STOP_TIMEOUT_S = 10.0


def node_factories(**node_kwargs: Any) -> list[Callable[[], WeedsegNode]]:
    """One factory per pipeline node, each passing ``node_kwargs`` (``context``, ``cli_args``...)."""
    return [lambda cls=cls: cls(**node_kwargs) for cls in NODE_CLASSES]


class PerNodeExecutors:
    """Executor-like: one :class:`SingleThreadedExecutor` per added node, each spun in a thread of its own.

    ``spin()`` returns when every executor has stopped (``shutdown()``, or rclpy shut down by Ctrl-C) and
    re-raises the first error an executor thread died of.  Whether a thread is still inside its executor is
    kept here under a lock (never from ``Thread.join`` / ``is_alive``: a ``KeyboardInterrupt`` raised while
    ``join`` waits can mark a running thread as stopped), so ``spin()`` never returns while a callback or a
    wait set of an executor is still running.
    """

    def __init__(self) -> None:
        self.executors: list[SingleThreadedExecutor] = []
        self._errors: list[BaseException] = []
        self._state = threading.Condition()
        self._stopping = False  # no executor thread enters its executor any more
        self._spinning = 0  # executor threads inside their executor
        self._finished = 0  # executor threads done (spun and returned, or never entered: stopping)

    @property
    def context(self) -> Any:
        """The context the nodes' executors wait on (the first node's)."""
        return self.executors[0].context

    def add_node(self, node: Node) -> None:
        executor = SingleThreadedExecutor(context=node.context)
        executor.add_node(node)
        self.executors.append(executor)

    def _spin(self, executor: SingleThreadedExecutor) -> None:
        with self._state:
            entered = not self._stopping
            self._spinning += entered
        try:
            if entered:
                spin_until_stopped(executor)
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            self._errors.append(err)
            self.shutdown()
        finally:
            with self._state:
                self._spinning -= entered
                self._finished += 1
                self._state.notify_all()

    def _wait(self, done: Callable[[], bool], timeout_s: float | None = None) -> bool:
        """Wait until ``done()`` (checked under the lock) or ``timeout_s``; whether it is done.  In short steps,
        so that Ctrl-C reaches the main thread."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        with self._state:
            while not done():
                left = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
                if left <= 0:
                    return False
                self._state.wait(left)
            return True

    def spin(self) -> None:
        """Spin every executor in its thread until all have stopped.  On Ctrl-C (``KeyboardInterrupt`` in the
        main thread, which waits in an interruptible lock, so it may come before rclpy's signal thread has
        woken the executors) the executors are shut down once that thread is done
        (:func:`~weedseg_ros.nodes.run.wait_for_signal_shutdown`), and every thread still inside its executor
        is waited for (at most ``_STOP_TIMEOUT_S``, through further Ctrl-Cs) before it is re-raised: the
        caller destroys the nodes next, which must not happen under a callback or a wait set still running."""
        threads = [threading.Thread(target=self._spin, args=(executor,), name=f"weedseg_all-{i}", daemon=True)
                   for i, executor in enumerate(self.executors)]
        try:
            for thread in threads:
                thread.start()
            self._wait(lambda: self._finished == len(threads))
        except KeyboardInterrupt:
            with self._state:
                self._stopping = True
            wait_for_signal_shutdown(self.context)
            self.shutdown()
            deadline = time.monotonic() + _STOP_TIMEOUT_S
            while True:
                try:
                    stopped = self._wait(lambda: self._spinning == 0, max(deadline - time.monotonic(), 0.0))
                    break
                except KeyboardInterrupt:
                    continue  # Ctrl-C again while stopping: the stop goes on
            if not stopped:
                print(f"weedseg_all: {self._spinning} executor thread(s) still running after {_STOP_TIMEOUT_S:g} s",
                      file=sys.stderr)
            raise
        if self._errors:
            raise self._errors[0]

    def shutdown(self) -> None:
        with self._state:
            self._stopping = True
        for executor in self.executors:
            executor.shutdown(timeout_sec=1.0)


def main(args: list[str] | None = None) -> int:
    """Console script ``weedseg_all``."""
    return run_nodes(node_factories(), args, executor_factory=PerNodeExecutors, program="weedseg_all", description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
