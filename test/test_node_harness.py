"""A small in-process harness for node tests (real rclpy, one executor, bounded spin loops).

Imported by the other ``test_node_*.py`` files; its own tests check the harness itself.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


class Harness:
    """The node under test plus a probe node that publishes inputs and collects outputs."""

    def __init__(self, context: rclpy.Context, *nodes: Node, executor: Any = None) -> None:
        self.context = context
        self.nodes = list(nodes)
        self.probe = Node(f"probe_{id(self):x}", context=context)
        self.executor = executor if executor is not None else SingleThreadedExecutor(context=context)
        for node in [*self.nodes, self.probe]:
            self.executor.add_node(node)
        self._publishers: dict[str, Any] = {}
        self.received: dict[str, list[Any]] = {}

    def publisher(self, topic: str, msg_type: type, qos: QoSProfile = RELIABLE) -> Any:
        """A probe publisher on ``topic`` (created once), waited for until a subscriber matched."""
        if topic not in self._publishers:
            pub = self.probe.create_publisher(msg_type, topic, qos)
            self._publishers[topic] = pub
            assert self.spin_until(lambda: pub.get_subscription_count() > 0), f"nobody subscribes {topic}"
        return self._publishers[topic]

    def collect(self, topic: str, msg_type: type, qos: QoSProfile = RELIABLE) -> list[Any]:
        """A list that fills with the messages published on ``topic``, waited for until matched."""
        box: list[Any] = []
        self.received[topic] = box
        sub = self.probe.create_subscription(msg_type, topic, box.append, qos)
        assert self.spin_until(lambda: sub.get_publisher_count() > 0), f"nobody publishes {topic}"
        return box

    def publish(self, topic: str, msg: Any, *, spin: float = 0.0) -> None:
        """Publish ``msg`` on ``topic`` then spin briefly so the node can take it."""
        self.publisher(topic, type(msg)).publish(msg)
        self.spin_for(spin)

    def deliver(self, node: Any, topic: str, msg: Any) -> None:
        """Publish ``msg`` and spin until ``node`` (a WeedsegNode) counted it as received on ``topic``.

        Best-effort (sensor-data) subscriptions drop bursts beyond their depth, so tests deliver one by one.
        """
        counts = node.diagnostics.received_total
        before = counts.get(topic, 0)
        self.publisher(topic, type(msg)).publish(msg)
        assert self.spin_until(lambda: counts.get(topic, 0) > before), f"{topic} message not received"

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin until ``predicate()`` holds or ``timeout`` seconds passed; returns the predicate."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` (lets in-flight messages arrive)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        """Destroy the probe and the nodes and shut the executor down."""
        for node in [*self.nodes, self.probe]:
            self.executor.remove_node(node)
        self.executor.shutdown()
        for node in [*self.nodes, self.probe]:
            node.destroy_node()


def test_harness_round_trip():
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        echo = Node("echo", context=context)
        out = echo.create_publisher(String, "/harness/out", RELIABLE)
        echo.create_subscription(String, "/harness/in", lambda m: out.publish(String(data=m.data + "!")), RELIABLE)
        harness = Harness(context, echo)
        try:
            got = harness.collect("/harness/out", String)
            harness.publish("/harness/in", String(data="hi"))
            assert harness.spin_until(lambda: len(got) == 1)
            assert got[0].data == "hi!"
        finally:
            harness.close()
    finally:
        rclpy.try_shutdown(context=context)
