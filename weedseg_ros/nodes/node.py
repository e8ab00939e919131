"""The weedseg node class: shared parameters (``qos.*``, ``diagnostics.*``), QoS, guarded callbacks.

:meth:`WeedsegNode.guarded` wraps a subscription callback: a :class:`~weedseg_ros.errors.WeedsegError` (bad
input) drops the message with a counted reason; any other exception is a bug, logged with its traceback and
counted as ``internal_error`` -- in neither case does the exception reach the executor, so one bad message
never stops the node (or, in the all-in-one process, every node).
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable, Mapping, Sequence

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from weedseg_ros import graph
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.stages.reports import drop_reason
from weedseg_ros.core.transforms import require_frame
from weedseg_ros.errors import ConfigError, StampError, WeedsegError
from weedseg_ros.msgs.geometry import odometry_to_matrix
from weedseg_ros.msgs.time import stamp_to_ns
from weedseg_ros.nodes.diagnostics import DiagnosticsConfig, NodeDiagnostics
from weedseg_ros.nodes.parameters import declare_config

__all__ = ["QosConfig", "FramesConfig", "CALIBRATION", "WeedsegNode", "reliability_profile", "header_stamp_ns",
           "latched_qos"]


_RELIABILITY = ("best_effort", "reliable")


@dataclasses.dataclass(frozen=True)
class QosConfig:
    """Quality of service of a node's subscriptions and publishers (parameters ``qos.*``)."""

    input_reliability: str = param(
        "best_effort", "reliability of sensor inputs (sensor-data profile by default)", choices=_RELIABILITY
    )
    input_depth: int = param(5, "queue depth of sensor inputs (clouds, images, camera infos)", min=1, max=10000, advanced=True)
    state_depth: int = param(
        50, "queue depth of the odometry and IMU inputs: small messages at 50-200 Hz, a deep queue keeps them "
        "through a busy moment (a lost odometry sample can cost a scan)", min=1, max=10000, advanced=True)
    output_reliability: str = param(
        "reliable", "reliability of outputs and of inputs from other weedseg nodes", choices=_RELIABILITY
    )
    depth: int = param(10, "queue depth of outputs and of inputs from other weedseg nodes", min=1, max=10000, advanced=True)
    newest_only: bool = param(
        True, "heavy inputs (the integrated and coloured clouds and their images) keep only the newest message "
        "while the node is busy, so latency cannot grow; each message skipped so is counted "
        "(drops skipped_while_busy)", advanced=True)

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class FramesConfig:
    """The frame names of the nodes that place or check data in frames."""

    odom_frame: str = param("odom", "odometry (world) frame")
    base_frame: str = param("base_link", "robot body frame")
    footprint_frame: str = param("base_footprint", "base_link projected onto the levelled ground")

    def __post_init__(self) -> None:
        validate(self)
        for name in ("odom_frame", "base_frame", "footprint_frame"):
            frame = getattr(self, name)
            if not frame.strip():
                raise ConfigError(f"FramesConfig.{name} must not be empty")
            if frame.startswith("/"):  # tf2 refuses such frame ids; incoming ones are compared without it
                raise ConfigError(f"FramesConfig.{name}={frame!r}: ROS 2 frame ids have no leading '/'")


#: The robot's frames and calibration (no tf2 here: extrinsics are parameters): one ``/**`` section of the
#: parameter file holds them for the whole graph; each node declares the ones it uses and passes over the others.
CALIBRATION = frozenset({f.name for f in dataclasses.fields(FramesConfig)}
                        | {"lidar_to_base", "camera_to_base", "imu_frame", "imu_to_base"})


def reliability_profile(reliability: str, depth: int, *, sensor: bool) -> QoSProfile:
    """A QoS profile: the sensor-data profile (or the default profile) with the given reliability and depth."""
    if sensor:
        profile = QoSProfile(
            history=qos_profile_sensor_data.history,
            depth=depth,
            reliability=qos_profile_sensor_data.reliability,
            durability=qos_profile_sensor_data.durability,
        )
    else:
        profile = QoSProfile(depth=depth)
    profile.reliability = ReliabilityPolicy.RELIABLE if reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT
    return profile


def header_stamp_ns(msg: Any, what: str = "message") -> int:
    """The header stamp of ``msg`` in ns; :class:`StampError` for a zero or invalid stamp."""
    stamp = stamp_to_ns(msg.header.stamp)
    if stamp <= 0:
        raise StampError(f"{what} has a zero stamp (the driver does not set header.stamp)")
    return stamp


def latched_qos() -> QoSProfile:
    """Reliable, transient-local, depth 1: a late subscriber still gets the last message (a description)."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _incompatibility(side: str, policy_kind: Any, qos: QoSProfile, qos_parameter: str | None) -> tuple[str, str]:
    """``(policy, message)`` of an incompatible-QoS event on a ``side`` ('subscription' or 'publisher') of ``qos``:
    the policy the two ends disagree on (``reliability``, ``durability``...) and what to change."""
    policy = getattr(policy_kind, "name", str(policy_kind)).removeprefix("RMW_QOS_POLICY_").lower()
    mine = f"{qos.reliability.name.lower()}, {qos.durability.name.lower()}"
    if side == "subscription":
        text = f"a publisher's QoS is incompatible with this subscription ({policy}; it requests {mine}): none of its messages arrive"
        if policy == "reliability" and qos_parameter:
            text += f"; a best-effort publisher (most sensor drivers) needs {qos_parameter}: best_effort"
    else:
        text = f"a subscriber's QoS is incompatible with this publisher ({policy}; it offers {mine}): it gets no message"
        if policy == "reliability" and qos_parameter:
            text += f"; a reliable subscriber needs {qos_parameter}: reliable"
        elif policy == "durability":
            text += "; subscribe with volatile durability (RViz: Durability Policy 'Volatile')"
    return policy, text


#: Parameters rclpy declares on every node itself.
_RCLPY_PARAMETERS = frozenset({"use_sim_time", "start_type_description_service"})


class WeedsegNode(Node):
    """An rclpy node with the shared weedseg parameters (``qos.*``, ``diagnostics.*``).

    ``TRAINING_ONLY``: names a parameter file may hold for the training tools, which this node does not use.

    ``parameter_overrides`` (list of :class:`rclpy.parameter.Parameter`) and any other
    :class:`rclpy.node.Node` keyword (``cli_args``, ``namespace``, ``context``...) are passed through, so tests and
    the all-in-one process build nodes with their own parameters.
    """

    TRAINING_ONLY: frozenset[str] = frozenset()

    def __init__(self, node_name: str, *, parameter_overrides: Sequence[Parameter] | None = None, **node_kwargs: Any) -> None:
        super().__init__(node_name, parameter_overrides=list(parameter_overrides or []),
                         automatically_declare_parameters_from_overrides=True, **node_kwargs)
        # rclpy declared every name given to this node (its public view of the overrides); the names are kept
        # for the unknown-parameter check and undeclared, so that the configs declare them with their types
        self._given_names = [n for n in self.list_parameters([], 0).names if n not in _RCLPY_PARAMETERS]
        for name in self._given_names:
            self.undeclare_parameter(name)
        self.qos_config: QosConfig = declare_config(self, QosConfig, "qos.")
        self.diagnostics_config: DiagnosticsConfig = declare_config(self, DiagnosticsConfig, "diagnostics.")
        self.diagnostics = NodeDiagnostics(self, self.diagnostics_config)

    def sensor_qos(self) -> QoSProfile:
        """QoS of sensor inputs (``qos.input_reliability``, ``qos.input_depth``)."""
        return reliability_profile(self.qos_config.input_reliability, self.qos_config.input_depth, sensor=True)

    def state_qos(self) -> QoSProfile:
        """QoS of the odometry and IMU inputs (``qos.input_reliability``, ``qos.state_depth``)."""
        return reliability_profile(self.qos_config.input_reliability, self.qos_config.state_depth, sensor=True)

    def output_qos(self) -> QoSProfile:
        """QoS of outputs and of inputs from other weedseg nodes (``qos.output_reliability``, ``qos.depth``)."""
        return reliability_profile(self.qos_config.output_reliability, self.qos_config.depth, sensor=False)

    def subscribe(self, msg_type: type, topic: str, callback: Callable[[Any], None], qos: QoSProfile, *,
                  expected: bool = True, heavy: bool = False, qos_parameter: str | None = None) -> Any:
        """Subscribe :meth:`guarded` ``callback`` to ``topic``; an ``expected`` input's silence makes the status WARN.

        Topics are relative, so ``__ns`` namespaces the graph; diagnostics name an input by the topic it
        resolves to (namespace and remapping applied), the name ``ros2 topic list`` shows.  A ``heavy`` input
        keeps only the newest message while the node is busy (queue depth 1) when ``qos.newest_only`` is set.
        On every input the messages the queue replaced by newer ones (a busy node: a full queue of depth 1
        or ``qos.*depth``) are counted as ``skipped_while_busy`` from the gaps in the publisher's sequence
        numbers (one publisher per input is assumed: a new one restarts the count).  The diagnostics show the
        input's matched publishers; a publisher whose QoS the subscription cannot accept is an
        ``incompatible_qos`` event whose log line names the policy and ``qos_parameter`` (the parameter that
        sets this input's reliability, if any).
        """
        name = self.resolve_topic_name(topic)
        guarded = self._counting_skips(name, self.guarded(name, callback))
        if heavy and self.qos_config.newest_only:
            qos = QoSProfile(history=qos.history, depth=1, reliability=qos.reliability, durability=qos.durability)
        events = SubscriptionEventCallbacks(incompatible_qos=lambda status: self.diagnostics.incompatible_qos(
            name, *_incompatibility("subscription", status.last_policy_kind, qos, qos_parameter)))
        subscription = self.create_subscription(msg_type, topic, guarded, qos, event_callbacks=events)
        self.diagnostics.watch_publishers(name, subscription.get_publisher_count)
        if expected:
            self.diagnostics.expect_input(name)
        return subscription

    def advertise(self, msg_type: type, topic: str, qos: QoSProfile, *, qos_parameter: str | None = None) -> Any:
        """A publisher of ``topic``; a subscriber whose QoS it cannot serve is an ``incompatible_qos`` event
        (counted, logged with the policy and ``qos_parameter``, the parameter that sets its reliability)."""
        name = self.resolve_topic_name(topic)
        events = PublisherEventCallbacks(incompatible_qos=lambda status: self.diagnostics.incompatible_qos(
            name, *_incompatibility("publisher", status.last_policy_kind, qos, qos_parameter)))
        return self.create_publisher(msg_type, topic, qos, event_callbacks=events)

    def guarded(self, input_name: str, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """Wrap a subscription callback: count the input, time it, turn exceptions into counted drops.

        A :class:`WeedsegError` means the message is bad: it is dropped, counted under :func:`drop_reason` and
        logged throttled.  An rclpy ``InvalidHandle`` while the node or its context is being destroyed (a
        publisher gone under a running callback: Ctrl-C), or an ``RCLError`` once the context is shut down (a
        publish after SIGINT/SIGTERM), is the node stopping, not a bug.  Any other exception
        is a bug: it is logged with its traceback and counted as ``internal_error``.  None propagates, so the
        executor keeps spinning.
        """

        def wrapper(msg: Any) -> None:
            self.diagnostics.received(input_name)
            start = time.perf_counter()
            try:
                callback(msg)
            except WeedsegError as err:
                self.diagnostics.drop(drop_reason(err), f"{input_name}: {err}")
            except RuntimeError as err:  # rclpy's InvalidHandle and RCLError are RuntimeErrors
                # a publisher destroyed, or its context shut down (SIGINT/SIGTERM), under a running callback
                if self._stopping():
                    self.get_logger().debug(f"{input_name}: not published, the node is shutting down")
                else:
                    self.diagnostics.internal_error(input_name, err)
            except Exception as err:  # noqa: BLE001 - documented: a bug must not stop the executor
                self.diagnostics.internal_error(input_name, err)
            else:
                self.diagnostics.processed(time.perf_counter() - start)

        return wrapper

    def _counting_skips(self, input_name: str, callback: Callable[[Any], None]) -> Callable[[Any, Any], None]:
        """``callback`` behind a counter of the messages the queue replaced by newer ones."""
        last: list[int | None] = [None]

        def with_info(msg: Any, info: Any) -> None:
            sequence = info.get("publication_sequence_number") if isinstance(info, Mapping) else None
            if isinstance(sequence, int):
                previous, last[0] = last[0], sequence
                if previous is not None and sequence > previous + 1:
                    skipped = sequence - previous - 1
                    self.diagnostics.skipped(input_name, skipped)
                    self.diagnostics.drop("skipped_while_busy", f"{input_name}: {skipped} older message(s) replaced "
                                          "by a newer one while the node was busy", count=skipped)
            callback(msg)

        return with_info

    def _stopping(self) -> bool:
        """The context is shutting down or this node's destruction was requested."""
        if not self.context.ok():
            return True
        try:
            with self.handle:
                return False
        except InvalidHandle:
            return True

    def queue_lengths(self) -> dict[str, int]:
        """What the node holds between messages, by name (``queue <name>`` in its diagnostics): its stage's
        :meth:`queue_lengths` (nodes with queues of their own add them)."""
        stage = getattr(self, "stage", None)
        return dict(stage.queue_lengths()) if stage is not None and hasattr(stage, "queue_lengths") else {}

    def odometry_pose(self, msg: Any) -> tuple[int, Any]:
        """``(stamp_ns, T_odom_base)`` of an Odometry message, checked to be ``odom_frame -> base_frame``.

        A wrong frame raises :class:`InputRejected` (``wrong_frame``), a zero stamp :class:`StampError`.
        """
        require_frame(msg.header.frame_id, self.frames.odom_frame, "odometry")
        require_frame(msg.child_frame_id or "", self.frames.base_frame, "odometry child frame")
        header_stamp_ns(msg, "odometry")
        return odometry_to_matrix(msg)

    def publish(self, publisher: Any, msg: Any) -> None:
        """Publish ``msg`` and count it for diagnostics."""
        publisher.publish(msg)
        self.diagnostics.published(publisher.topic_name)

    def unknown_parameters(self) -> list[str]:
        """Names given to this node that it does not declare (typos in the parameter file), but for the
        :data:`CALIBRATION` of other nodes and :attr:`TRAINING_ONLY` ones."""
        return sorted(name for name in self._given_names if not self.has_parameter(name)
                      and name not in self.TRAINING_ONLY and name not in CALIBRATION)

    def warn_unknown_parameters(self) -> None:
        """Log a warning naming every given name that this node does not declare, and which given names are
        for the training tools only."""
        unknown = self.unknown_parameters()
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameter(s) {unknown}: check the parameter file")
        training = sorted(set(self._given_names) & self.TRAINING_ONLY)
        if training:
            self.get_logger().info(f"parameter(s) {training} are for the training tools: this node uses the model "
                                   "file's feature settings (model_path)")

    def log_ready(self) -> None:
        """One start-up line with the (remapped) topics, so a wrong remap shows at once."""
        inputs = sorted({s.topic_name for s in self.subscriptions})
        outputs = sorted({p.topic_name for p in self.publishers} - {"/rosout", "/parameter_events", graph.topic("diagnostics")})
        self.get_logger().info(f"ready: subscribed to {', '.join(inputs)}; publishing {', '.join(outputs)}")
