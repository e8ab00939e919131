"""A node shell's inputs, outputs and configs, taken from its :class:`weedseg_ros.graph.NodeSpec`.

``subscribe(node, key, callback)`` and ``publisher(node, key)`` give the topic name, message type and QoS
class the graph description states for the shell's node (``node.spec``); ``declare_configs`` declares its
config classes with their prefixes.  So a shell names ports by key and never writes a topic.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from rclpy.qos import QoSProfile

from weedseg_ros import graph

__all__ = ["message_class", "qos_profile", "subscribe", "publisher", "declare_configs"]


def message_class(type_name: str) -> type:
    """The rclpy message class of a ROS 2 type name (``sensor_msgs/msg/PointCloud2``)."""
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


#: The parameter that sets the reliability of each QoS class (latched: fixed, reliable transient-local).
_RELIABILITY_PARAMETER = {"sensor": "qos.input_reliability", "state": "qos.input_reliability",
                         "output": "qos.output_reliability", "latched": None}


def qos_profile(node: Any, qos_class: str) -> QoSProfile:
    """The node's QoS profile of a :data:`weedseg_ros.graph.QOS_CLASSES` class."""
    from weedseg_ros.nodes.node import latched_qos

    profiles = {"sensor": node.sensor_qos, "state": node.state_qos, "output": node.output_qos, "latched": latched_qos}
    return profiles[qos_class]()


def subscribe(node: Any, key: str, callback: Callable[[Any], None], *, topic: str | None = None,
              msg_type: type | None = None) -> Any:
    """Subscribe ``callback`` to the node's input ``key`` (``topic`` / ``msg_type``: an image transport's)."""
    port = node.spec.input(key)
    return node.subscribe(msg_type or message_class(graph.message_type(key)), topic or graph.topic(key), callback,
                          qos_profile(node, port.qos), expected=port.expected, heavy=port.heavy,
                          qos_parameter=_RELIABILITY_PARAMETER[port.qos])


def publisher(node: Any, key: str) -> Any:
    """A publisher of the node's output ``key``."""
    port = node.spec.output(key)
    return node.advertise(message_class(graph.message_type(key)), graph.topic(key), qos_profile(node, port.qos),
                          qos_parameter=_RELIABILITY_PARAMETER[port.qos])


def declare_configs(node: Any) -> dict[str, Any]:
    """Every config of the node's spec, declared as parameters (``nodes.parameters.declare_config``), by key."""
    from weedseg_ros.nodes.parameters import declare_config

    return {use.key: declare_config(node, graph.resolve(use.cls), use.prefix) for use in node.spec.configs}
