"""The body of every ``main()``: parse ``--help``, start rclpy, build the nodes, spin, stop cleanly.

:func:`run_node` / :func:`run_nodes`: a start-up failure (bad parameter, bad model file) prints one clear
line and returns exit code 1.
"""

from __future__ import annotations

import inspect
import sys
import time
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import uninstall_signal_handlers

from weedseg_ros import graph
from weedseg_ros.dds import use_package_dds_profile
from weedseg_ros.errors import ConfigError, WeedsegError
from weedseg_ros.nodes.node import WeedsegNode
from weedseg_ros.params import ParameterFiles, params_files_in

__all__ = ["run_node", "run_nodes", "spin_until_stopped", "wait_for_signal_shutdown"]

#: How long a Ctrl-C stop waits for rclpy's signal thread to shut the context down.
SIGNAL_SHUTDOWN_WAIT_S = 1.0


_EPILOG = (
    "ROS arguments follow --ros-args, e.g. --ros-args --params-file config/weedseg.yaml "
    f"-p name:=value -r {graph.topic('lidar_points')}:=/velodyne_points (remap the relative names: they also hold in a "
    "namespace); every parameter, its range and default is in config/weedseg.yaml."
)


def _parse_command_line(args: Sequence[str] | None, program: str, description: str) -> list[str]:
    """Handle ``--help`` (and refuse unknown non-ROS arguments) before rclpy starts; the full argv back."""
    import argparse

    from rclpy.utilities import remove_ros_args

    argv = list(sys.argv if args is None else args)
    if not argv:
        argv = [program]
    parser = argparse.ArgumentParser(
        prog=program, description=description, epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.parse_args(remove_ros_args(argv)[1:])
    return argv


def spin_until_stopped(executor: Any) -> None:
    """``executor.spin()`` until it is shut down or its context is (SIGINT / SIGTERM: rclpy's signal handler
    shuts the context down from a thread of its own).  An ``RCLError`` raised because the context became
    invalid while the executor was building its wait set is that stop too; with a valid context it is raised."""
    try:
        executor.spin()
    except ExternalShutdownException:
        pass
    except RuntimeError:  # rclpy's RCLError
        if executor.context.ok():
            raise


def wait_for_signal_shutdown(context: Any, timeout_s: float = SIGNAL_SHUTDOWN_WAIT_S) -> bool:
    """After Ctrl-C: wait until rclpy's signal thread has shut ``context`` down (at most ``timeout_s``); whether it is.

    On SIGINT that thread triggers every executor's signal guard condition, then shuts the contexts down,
    while the main thread may already handle the ``KeyboardInterrupt``.  ``executor.shutdown()`` unregisters
    its signal guard condition from the list the thread is walking, so it must wait for this first.
    Further Ctrl-Cs while waiting do not cut the wait short."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            while context.ok() and time.monotonic() < deadline:
                time.sleep(0.005)
            return not context.ok()
        except KeyboardInterrupt:
            continue


def run_nodes(
    node_factories: Iterable[Callable[[], Node]],
    args: Sequence[str] | None = None,
    *,
    executor_factory: Callable[[], Any] = SingleThreadedExecutor,
    program: str = "weedseg",
    description: str = "",
) -> int:
    """Init rclpy, build the nodes, spin until Ctrl-C / shutdown, clean up; return the exit code.

    ``args`` is a full argv (program name first; default ``sys.argv``); ``--help`` prints the usage with
    ``description`` and exits 0 before rclpy starts.

    A start-up failure (a :class:`WeedsegError` such as a bad parameter or model file, an rclpy parameter
    error, an unparsable parameter file) prints ``<program>: start-up failed: <reason>`` on stderr and returns 1.
    """
    try:
        # read once, before rcl (it parses them in _parse_command_line already): what rcl refuses, with the fix
        param_files = ParameterFiles.read(params_files_in(list(sys.argv if args is None else args)))
        argv = _parse_command_line(args, program, description)
        use_package_dds_profile()
        rclpy.init(args=argv)
    except SystemExit as done:  # --help (0) or an unknown argument (2)
        return int(done.code or 0)
    except (RuntimeError, ConfigError) as err:  # e.g. an unparsable --params-file or bad --ros-args
        print(f"{program}: start-up failed: {err}".rstrip(), file=sys.stderr)
        return 1
    nodes: list[Node] = []
    executor = None
    try:
        try:
            for factory in node_factories:
                nodes.append(factory())
            # a later value of another type than an earlier one for these nodes: rcl kept the earlier one
            param_files.slots(nodes=[node.get_fully_qualified_name() for node in nodes])
        except (WeedsegError, ParameterException, RuntimeError) as err:
            print(f"{program}: start-up failed: {err}", file=sys.stderr)
            return 1
        except (KeyboardInterrupt, ExternalShutdownException):
            return 0  # stopped while starting up: a clean stop, not a failure
        executor = executor_factory()
        misplaced = param_files.misplaced({n.get_name(): n.get_fully_qualified_name() for n in nodes})
        for node in nodes:
            for name, message in misplaced:
                if name == node.get_name():
                    node.get_logger().warning(message)
            if isinstance(node, WeedsegNode):
                node.warn_unknown_parameters()
                node.log_ready()
            executor.add_node(node)
        try:
            spin_until_stopped(executor)
        except KeyboardInterrupt:
            wait_for_signal_shutdown(executor.context)
        return 0
    finally:
        if executor is not None:
            executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        uninstall_signal_handlers()  # rclpy.shutdown() would; try_shutdown() leaves its signal thread running


def run_node(node_class: Callable[[], Node], args: Sequence[str] | None = None) -> int:
    """The body of a node's ``main()``: one node on a single-threaded executor; returns the exit code.

    The program name is the node's default name, the ``--help`` text its module's docstring.
    """
    try:
        program = inspect.signature(node_class).parameters["node_name"].default
    except (KeyError, TypeError, ValueError):
        program = getattr(node_class, "__name__", "weedseg")
    module = sys.modules.get(getattr(node_class, "__module__", ""), None)
    return run_nodes([node_class], args, program=str(program), description=(module.__doc__ or "") if module else "")
