"""Start the graph's nodes as separate processes (one per node, as the launch file does), or ``weedseg_all``.

:class:`NodeProcesses` runs each node's console-script module (``weedseg_ros.graph.NODES``) with
``--ros-args --params-file ...``, waits until every node has joined the ROS graph, and stops them with
SIGINT (then SIGTERM/SIGKILL if they hang), collecting their logs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from weedseg_ros import graph
from weedseg_ros.dds import use_package_dds_profile
from weedseg_ros.errors import WeedsegError

__all__ = ["ALL_IN_ONE", "GRAPH_NODES", "NodeProcesses", "GraphStartError", "wait_for_nodes"]

#: The on-robot nodes, in pipeline order: (node name, module).
GRAPH_NODES: tuple[tuple[str, str], ...] = tuple((spec.name, spec.module) for spec in graph.NODES)

#: All nodes in one process (``weedseg_all``): a name :class:`NodeProcesses` also takes.
ALL_IN_ONE = graph.ALL_IN_ONE


class GraphStartError(WeedsegError, RuntimeError):
    """A node process exited during start-up or did not join the ROS graph in time."""


def _ros_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def wait_for_nodes(node: Any, names: Sequence[str], timeout_s: float, processes: Mapping[str, subprocess.Popen] | None = None,
                   namespace: str = "/") -> None:
    """Block until every node in ``names`` (in ``namespace``) is visible in the graph from ``node``;
    :class:`GraphStartError`.  The namespace counts: another graph's nodes of the same names do not."""
    deadline = time.monotonic() + timeout_s
    missing = set(names)
    namespace = "/" + namespace.strip("/")
    while time.monotonic() < deadline:
        missing = set(names) - {name for name, ns in node.get_node_names_and_namespaces() if ns == namespace}
        if not missing:
            return
        for name, process in (processes or {}).items():
            if process.poll() is not None:
                raise GraphStartError(f"node {name} exited with code {process.returncode} during start-up")
        time.sleep(0.1)
    raise GraphStartError(f"nodes {sorted(missing)} did not join the ROS graph within {timeout_s:.0f} s")


class NodeProcesses:
    """Context manager running ``nodes`` (subset of :data:`GRAPH_NODES` names, or ``weedseg_all``) as processes.

    ``param_files`` are passed in order, ``parameters`` as ``-p name:=value`` for every node,
    ``node_parameters`` (``{node: {name: value}}``) only to the node named, ``ros_arguments`` after them
    (``["-r", "__ns:=/robot1"]``),
    ``env`` is merged into the environment (e.g. ``ROS_DOMAIN_ID``).  Logs go to ``log_dir`` (a temporary
    directory by default): ``<node>.log`` holds stdout and stderr.
    """

    def __init__(self, nodes: Sequence[str], param_files: Sequence[str | Path] = (), *,
                 parameters: Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None,
                 log_dir: str | Path | None = None, extra_env_per_node: Mapping[str, Mapping[str, str]] | None = None,
                 node_parameters: Mapping[str, Mapping[str, Any]] | None = None,
                 ros_arguments: Sequence[str] = ()) -> None:
        modules = dict((*GRAPH_NODES, ALL_IN_ONE))
        unknown = [n for n in nodes if n not in modules]
        if unknown:
            raise GraphStartError(f"unknown node(s) {unknown}; the graph has {list(modules)}")
        self.nodes = tuple(nodes)
        self.modules = modules
        self.param_files = [Path(f) for f in param_files]
        self.parameters = dict(parameters or {})
        self.node_parameters = {name: dict(values) for name, values in (node_parameters or {}).items()}
        self.ros_arguments = list(ros_arguments)
        self.env = dict(os.environ, **(env or {}))
        use_package_dds_profile(self.env)
        self.extra_env_per_node = dict(extra_env_per_node or {})
        self._tmp = None if log_dir is not None else tempfile.TemporaryDirectory(prefix="weedseg_nodes_")
        self.log_dir = Path(log_dir) if log_dir is not None else Path(self._tmp.name)
        self.processes: dict[str, subprocess.Popen] = {}
        self._logs: dict[str, Any] = {}

    def command(self, name: str) -> list[str]:
        """The command line that starts node ``name``."""
        cmd = [sys.executable, "-m", self.modules[name], "--ros-args"]
        for file in self.param_files:
            cmd += ["--params-file", str(file)]
        for key, value in {**self.parameters, **self.node_parameters.get(name, {})}.items():
            cmd += ["-p", f"{key}:={_ros_value(value)}"]
        return cmd + self.ros_arguments

    def start(self) -> NodeProcesses:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for name in self.nodes:
            log = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - closed in stop()
            self._logs[name] = log
            env = dict(self.env, **self.extra_env_per_node.get(name, {}))
            self.processes[name] = subprocess.Popen(self.command(name), stdout=log, stderr=subprocess.STDOUT, env=env)
        return self

    def wait_ready(self, node: Any, timeout_s: float = 60.0) -> None:
        """Wait until every started node is in the ROS graph (seen from ``node``) and has logged its ``ready:``
        line (the end of its start-up), so that a node of the same name that has just exited, still in the
        graph's discovery cache, does not count; :class:`GraphStartError` on a timeout or an early exit."""
        started = time.monotonic()
        nodes_of = {name: [n for n, _ in GRAPH_NODES] if name == ALL_IN_ONE[0] else [name] for name in self.nodes}
        names = [graph_node for graph_nodes in nodes_of.values() for graph_node in graph_nodes]
        namespace = next((arg.split(":=", 1)[1] for arg in self.ros_arguments if arg.startswith("__ns:=")), "/")
        wait_for_nodes(node, names, timeout_s, self.processes, namespace)
        deadline = started + timeout_s
        while True:
            logs = {name: self.log(name) for name in nodes_of}
            missing = [graph_node for name, graph_nodes in nodes_of.items() for graph_node in graph_nodes
                       if f"{graph_node}]: ready:" not in logs[name]]
            if not missing:
                return
            for name, process in self.processes.items():
                if process.poll() is not None:
                    raise GraphStartError(f"node {name} exited with code {process.returncode} during start-up")
            if time.monotonic() > deadline:
                raise GraphStartError(f"nodes {missing} did not finish their start-up within {timeout_s:.0f} s")
            time.sleep(0.1)

    def exited(self) -> dict[str, int]:
        """Nodes that have exited, with their exit codes."""
        return {n: p.returncode for n, p in self.processes.items() if p.poll() is not None}

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """SIGINT every node, escalate if needed; exit codes by node."""
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        codes = {}
        for name, process in self.processes.items():
            try:
                codes[name] = process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                process.terminate()
                try:
                    codes[name] = process.wait(timeout=3.0)
                except subprocess.TimeoutExpired:
                    process.kill()
                    codes[name] = process.wait()
        for log in self._logs.values():
            log.close()
        self._logs.clear()
        return codes

    def __enter__(self) -> NodeProcesses:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
