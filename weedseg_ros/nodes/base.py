"""What every weedseg node shares: parameters from config dataclasses, QoS, diagnostics, guarded callbacks.

* :func:`declare_config` turns a frozen config dataclass (fields declared with
  :func:`weedseg_ros.core.config.param`) into read-only ROS parameters with descriptors (description,
  range, allowed values) and returns the validated config instance.  Parameters are read at start-up
  (read-only descriptors): a node's core objects hold state that a live change would silently corrupt.
* :class:`NodeDiagnostics` counts inputs, processing time, outputs and drops by reason, logs each drop
  reason throttled, and publishes ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` (1 Hz default).
* :meth:`WeedsegNode.guarded` wraps a subscription callback: a :class:`~weedseg_ros.errors.WeedsegError`
  (bad input) drops the message with a counted reason; any other exception is a bug, logged with its
  traceback and counted as ``internal_error`` -- in neither case does the exception reach the executor, so
  one bad message never stops the node (or, in the all-in-one process, every node).
* :func:`run_node` / :func:`run_nodes` are the body of every ``main()``: a start-up failure (bad parameter,
  bad model file) prints one clear line and returns exit code 1.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import sys
import threading
import time
import traceback
import types
import typing
from typing import Any, Callable, Iterable, Mapping, Sequence, TypeVar

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import uninstall_signal_handlers
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from weedseg_ros import graph
from weedseg_ros.core.config import param, param_spec, validate
from weedseg_ros.core.stages.reports import drop_reason
from weedseg_ros.core.transforms import require_frame
from weedseg_ros.dds import use_package_dds_profile
from weedseg_ros.errors import ConfigError, InputRejected, StampError, WeedsegError
from weedseg_ros.msgs.geometry import odometry_to_matrix
from weedseg_ros.msgs.time import stamp_to_ns
from weedseg_ros.params import ParameterFiles, params_files_in

__all__ = [
    "declare_config",
    "QosConfig",
    "FramesConfig",
    "DiagnosticsConfig",
    "InputRejected",
    "drop_reason",
    "NodeDiagnostics",
    "WeedsegNode",
    "run_node",
    "run_nodes",
    "spin_until_stopped",
    "header_stamp_ns",
    "require_frame",
]

ConfigT = TypeVar("ConfigT")

_DOUBLE_LIMIT = sys.float_info.max
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1

_SCALAR_TYPES = {
    bool: Parameter.Type.BOOL,
    int: Parameter.Type.INTEGER,
    float: Parameter.Type.DOUBLE,
    str: Parameter.Type.STRING,
}
_ARRAY_TYPES = {
    bool: Parameter.Type.BOOL_ARRAY,
    int: Parameter.Type.INTEGER_ARRAY,
    float: Parameter.Type.DOUBLE_ARRAY,
    str: Parameter.Type.STRING_ARRAY,
}


# --------------------------------------------------------------------------------------------------
# Parameters from config dataclasses
# --------------------------------------------------------------------------------------------------


def _strip_optional(annotation: Any) -> Any:
    """``X`` for ``X | None`` / ``Optional[X]``; the annotation itself otherwise."""
    origin = typing.get_origin(annotation)
    if origin is typing.Union or (hasattr(types, "UnionType") and origin is types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def _parameter_type(field: dataclasses.Field, annotation: Any) -> Parameter.Type:
    """The ROS parameter type of a config field (from its annotation, else its default)."""
    annotation = _strip_optional(annotation)
    if annotation in _SCALAR_TYPES:
        return _SCALAR_TYPES[annotation]
    if typing.get_origin(annotation) is tuple:
        element_types = {a for a in typing.get_args(annotation) if a is not Ellipsis}
        if len(element_types) == 1 and next(iter(element_types)) in _ARRAY_TYPES:
            return _ARRAY_TYPES[next(iter(element_types))]
    default = field.default
    if isinstance(default, tuple) and default:
        kinds = {type(v) for v in default}
        if len(kinds) == 1 and next(iter(kinds)) in _ARRAY_TYPES:
            return _ARRAY_TYPES[next(iter(kinds))]
    if type(default) in _SCALAR_TYPES:
        return _SCALAR_TYPES[type(default)]
    raise TypeError(
        f"config field {field.name!r} ({annotation!r}) has no ROS parameter type: "
        "use bool, int, float, str or a homogeneous tuple of them"
    )


def _descriptor(name: str, ptype: Parameter.Type, field: dataclasses.Field) -> ParameterDescriptor:
    """A read-only descriptor carrying the field's description, range and allowed values."""
    spec = param_spec(field)
    descriptor = ParameterDescriptor(name=name, type=ptype.value, description=spec.description, read_only=True)
    constraints = []
    if spec.choices is not None:
        constraints.append("one of: " + ", ".join(str(c) for c in spec.choices))
    if spec.min is not None or spec.max is not None:
        low = "-inf" if spec.min is None else repr(spec.min)
        high = "inf" if spec.max is None else repr(spec.max)
        constraints.append(f"{'each value ' if ptype in _ARRAY_TYPES.values() else ''}in [{low}, {high}]")
        if ptype == Parameter.Type.DOUBLE:
            descriptor.floating_point_range = [
                FloatingPointRange(
                    from_value=-_DOUBLE_LIMIT if spec.min is None else float(spec.min),
                    to_value=_DOUBLE_LIMIT if spec.max is None else float(spec.max),
                    step=0.0,
                )
            ]
        elif ptype == Parameter.Type.INTEGER:
            descriptor.integer_range = [
                IntegerRange(
                    from_value=_INT64_MIN if spec.min is None else math.ceil(spec.min),
                    to_value=_INT64_MAX if spec.max is None else math.floor(spec.max),
                    step=0,
                )
            ]
    descriptor.additional_constraints = "; ".join(constraints)
    return descriptor


def _coerce_override(node: Node, name: str, ptype: Parameter.Type) -> None:
    """Make a YAML/CLI override fit the declared type where that is lossless.

    rclpy refuses an integer override (``1``) for a double parameter and types an empty list as a byte
    array; both are what people write in YAML, so they are converted here before declaration.
    """
    overrides = getattr(node, "_parameter_overrides", None)
    if not isinstance(overrides, dict) or name not in overrides:
        return
    value = overrides[name].value
    fixed = None
    if ptype == Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        fixed = float(value)
    elif ptype == Parameter.Type.DOUBLE_ARRAY and isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        fixed = [float(v) for v in value]
    elif ptype in _ARRAY_TYPES.values() and isinstance(value, (list, tuple)) and len(value) == 0:
        fixed = []
    if fixed is not None:
        overrides[name] = Parameter(name, ptype, fixed)


def _parameter_value(node: Node, name: str, default: Any) -> Any:
    """The declared value, or ``default`` for a typed parameter that was declared without a value."""
    try:
        value = node.get_parameter(name).value
    except ParameterUninitializedException:
        return default
    if value is None:
        return default
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return tuple(value)
    return value


def declare_config(
    node: Node, config_class: type[ConfigT], prefix: str = "", *, shared: Mapping[str, Any] | None = None
) -> ConfigT:
    """Declare one read-only ROS parameter per field of ``config_class`` and return the validated config.

    Parameter ``f"{prefix}{field}"`` gets the field's default, its description and range (descriptor),
    tuples become typed arrays (an empty default is declared by type, never as ``[]``), nested config
    dataclasses become ``f"{prefix}{field}."`` sub-parameters.  Fields named in ``shared`` are not declared
    again but take the given value (e.g. the calibration every node declares once).  Raises :class:`ConfigError` naming the
    parameter when a value has the wrong type or is out of range.
    """
    if not dataclasses.is_dataclass(config_class):
        raise TypeError(f"{config_class!r} is not a config dataclass")
    hints = typing.get_type_hints(config_class)
    values: dict[str, Any] = {}
    names: dict[str, str] = {}
    for field in dataclasses.fields(config_class):
        if not field.init:
            continue
        name = f"{prefix}{field.name}"
        names[field.name] = name
        if shared and field.name in shared:
            values[field.name] = shared[field.name]
            continue
        annotation = _strip_optional(hints.get(field.name, Any))
        if dataclasses.is_dataclass(annotation):
            values[field.name] = declare_config(node, annotation, f"{name}.")
            continue
        default = field.default
        if default is dataclasses.MISSING and field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
        ptype = _parameter_type(field, hints.get(field.name, Any))
        descriptor = _descriptor(name, ptype, field)
        _coerce_override(node, name, ptype)
        unset = default is None or default is dataclasses.MISSING or (isinstance(default, tuple) and not default)
        initial = ptype if unset else (list(default) if isinstance(default, tuple) else default)
        try:
            node.declare_parameter(name, initial, descriptor)
        except ParameterException as err:
            expected = ptype.name.lower()
            raise ConfigError(
                f"node '{node.get_name()}': parameter '{name}' ({expected}"
                f"{', ' + descriptor.additional_constraints if descriptor.additional_constraints else ''})"
                f" was rejected: {err}"
            ) from err
        value = _parameter_value(node, name, None if default is dataclasses.MISSING else default)
        if value is None and default is dataclasses.MISSING:
            raise ConfigError(f"node '{node.get_name()}': parameter '{name}' is required and was not given")
        values[field.name] = value
    try:
        return config_class(**values)
    except ConfigError as err:
        text = str(err)
        culprits = [p for f, p in names.items() if f"{config_class.__name__}.{f}" in text or f"'{f}'" in text]
        where = f"parameter '{culprits[0]}'" if culprits else f"parameters {sorted(names.values())}"
        raise ConfigError(f"node '{node.get_name()}': {where}: {err}") from err


# --------------------------------------------------------------------------------------------------
# Shared node configuration
# --------------------------------------------------------------------------------------------------

_RELIABILITY = ("best_effort", "reliable")


@dataclasses.dataclass(frozen=True)
class QosConfig:
    """Quality of service of a node's subscriptions and publishers (parameters ``qos.*``)."""

    input_reliability: str = param(
        "best_effort", "reliability of sensor inputs (sensor-data profile by default)", choices=_RELIABILITY
    )
    input_depth: int = param(5, "queue depth of sensor inputs (clouds, images, camera infos)", min=1, max=10000)
    state_depth: int = param(
        50, "queue depth of the odometry and IMU inputs: small messages at 50-200 Hz, a deep queue keeps them "
        "through a busy moment (a lost odometry sample can cost a scan)", min=1, max=10000)
    output_reliability: str = param(
        "reliable", "reliability of outputs and of inputs from other weedseg nodes", choices=_RELIABILITY
    )
    depth: int = param(10, "queue depth of outputs and of inputs from other weedseg nodes", min=1, max=10000)
    newest_only: bool = param(
        True, "heavy inputs (the integrated and coloured clouds and their images) keep only the newest message "
        "while the node is busy, so latency cannot grow; each message skipped so is counted "
        "(drops skipped_while_busy)")

    def __post_init__(self) -> None:
        validate(self)


@dataclasses.dataclass(frozen=True)
class FramesConfig:
    """Frame names and calibration shared by all nodes (no tf2 here: extrinsics are parameters)."""

    odom_frame: str = param("odom", "odometry (world) frame")
    base_frame: str = param("base_link", "robot body frame")
    footprint_frame: str = param("base_footprint", "base_link projected onto the levelled ground")
    lidar_to_base: tuple[float, ...] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "lidar pose in base_link: x, y, z [m], roll, pitch, yaw [rad]"
    )
    camera_to_base: tuple[float, ...] = param(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        "camera optical frame pose in base_link: x, y, z [m], roll, pitch, yaw [rad]",
    )

    def __post_init__(self) -> None:
        validate(self)
        for name in ("odom_frame", "base_frame", "footprint_frame"):
            frame = getattr(self, name)
            if not frame.strip():
                raise ConfigError(f"FramesConfig.{name} must not be empty")
            if frame.startswith("/"):  # tf2 refuses such frame ids; incoming ones are compared without it
                raise ConfigError(f"FramesConfig.{name}={frame!r}: ROS 2 frame ids have no leading '/'")
        for name in ("lidar_to_base", "camera_to_base"):
            value = getattr(self, name)
            if len(value) != 6 or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"FramesConfig.{name}={value!r} must be 6 finite numbers [x, y, z, roll, pitch, yaw]")


@dataclasses.dataclass(frozen=True)
class DiagnosticsConfig:
    """How a node reports on ``/diagnostics`` and in its log (parameters ``diagnostics.*``)."""

    period: float = param(1.0, f"period of the {graph.topic('diagnostics')} status [s]", min=0.05, max=60.0)
    log_throttle: float = param(5.0, "minimum interval between two log lines of the same drop reason [s]", min=0.0, max=3600.0)
    stale_after: float = param(3.0, "an input silent for this long makes the status WARN [s]", min=0.1, max=3600.0)

    def __post_init__(self) -> None:
        validate(self)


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


# --------------------------------------------------------------------------------------------------
# Input checks, drops and diagnostics
# --------------------------------------------------------------------------------------------------


def header_stamp_ns(msg: Any, what: str = "message") -> int:
    """The header stamp of ``msg`` in ns; :class:`StampError` for a zero or invalid stamp."""
    stamp = stamp_to_ns(msg.header.stamp)
    if stamp <= 0:
        raise StampError(f"{what} has a zero stamp (the driver does not set header.stamp)")
    return stamp


def latched_qos() -> QoSProfile:
    """Reliable, transient-local, depth 1: a late subscriber still gets the last message (a description)."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class _Counts:
    """Messages received / published, drops, events and unmatched inputs by key, processed messages and their
    processing time; kept twice by :class:`NodeDiagnostics`: over the current period and since start."""

    def __init__(self) -> None:
        self.received: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.drops: dict[str, int] = {}
        self.events: dict[str, int] = {}
        self.unmatched: dict[str, int] = {}
        self.skipped: dict[str, int] = {}  # by input: messages its queue replaced while the node was busy
        self.processed = 0
        self.time_sum = 0.0
        self.time_max = 0.0

    def add(self, kind: str, key: str, count: int = 1) -> int:
        """Count ``count`` under ``key`` in the ``kind`` table ('received', 'published', 'drops', 'events', 'unmatched',
        'skipped')."""
        table = getattr(self, kind)
        table[key] = table.get(key, 0) + count
        return table[key]

    def add_processed(self, seconds: float) -> None:
        self.processed += 1
        self.time_sum += seconds
        self.time_max = max(self.time_max, seconds)

    def copy(self) -> "_Counts":
        copied = _Counts()
        copied.received, copied.published = dict(self.received), dict(self.published)
        copied.drops, copied.events, copied.unmatched = dict(self.drops), dict(self.events), dict(self.unmatched)
        copied.skipped = dict(self.skipped)
        copied.processed, copied.time_sum, copied.time_max = self.processed, self.time_sum, self.time_max
        return copied


def _mean_time(counts: _Counts) -> float:
    return counts.time_sum / counts.processed if counts.processed else 0.0


class NodeDiagnostics:
    """Counts a node's inputs, outputs, processing time and drops; publishes them on ``/diagnostics``."""

    def __init__(self, node: Node, config: DiagnosticsConfig) -> None:
        self._node = node
        self._config = config
        self._lock = threading.Lock()
        self._window = _Counts()
        self._total = _Counts()
        self._window_start = time.monotonic()
        self._started = self._window_start
        self._last_input: dict[str, float] = {}
        self._expected: list[str] = []
        self._loggers: dict[str, Any] = {}
        self._publisher = node.create_publisher(DiagnosticArray, graph.topic("diagnostics"), QoSProfile(depth=10))
        self._group = MutuallyExclusiveCallbackGroup()
        self._timer = node.create_timer(config.period, self.publish, callback_group=self._group)

    @property
    def drops_total(self) -> dict[str, int]:
        """Drops by reason since start."""
        return self._total.drops

    @property
    def events_total(self) -> dict[str, int]:
        """Events by reason since start."""
        return self._total.events

    @property
    def unmatched_total(self) -> dict[str, int]:
        """Inputs left unused by design, by reason, since start."""
        return self._total.unmatched

    @property
    def received_total(self) -> dict[str, int]:
        """Messages received by input since start."""
        return self._total.received

    @property
    def published_total(self) -> dict[str, int]:
        """Messages published by topic since start."""
        return self._total.published

    @property
    def processed_total(self) -> int:
        """Messages handled successfully since start."""
        return self._total.processed

    def _count(self, kind: str, key: str, count: int = 1) -> int:
        """Count ``count`` in the period and in the totals; the total count."""
        with self._lock:
            self._window.add(kind, key, count)
            return self._total.add(kind, key, count)

    # counting ------------------------------------------------------------------------------------
    def expect_input(self, name: str) -> None:
        """Register an input whose silence (``diagnostics.stale_after``) makes the status WARN."""
        if name not in self._expected:
            self._expected.append(name)

    def received(self, name: str) -> None:
        """Count one message received on input ``name``."""
        with self._lock:  # status() copies _last_input under the lock
            self._window.add("received", name)
            self._total.add("received", name)
            self._last_input[name] = time.monotonic()

    def skipped(self, name: str, count: int) -> None:
        """Count ``count`` messages of input ``name`` its queue replaced by newer ones (also a drop, by reason)."""
        self._count("skipped", name, count)

    def processed(self, seconds: float) -> None:
        """Count one successfully handled message and its processing time."""
        with self._lock:
            self._window.add_processed(seconds)
            self._total.add_processed(seconds)

    def published(self, topic: str) -> None:
        """Count one message published on ``topic``."""
        self._count("published", topic)

    def _logger(self, reason: str) -> Any:
        # One child logger per reason: rclpy throttles per call site *and* logger, so reasons do not
        # silence each other.
        logger = self._loggers.get(reason)
        if logger is None:
            logger = self._node.get_logger().get_child(reason)
            self._loggers[reason] = logger
        return logger

    def drop(self, reason: str, message: str, count: int = 1) -> None:
        """Count ``count`` dropped inputs under ``reason`` and log ``message`` (throttled per reason)."""
        count = self._count("drops", reason, count)
        self._logger(reason).warning(
            f"dropped ({reason}, {count} so far): {message}", throttle_duration_sec=self._config.log_throttle
        )

    def event(self, reason: str, message: str) -> None:
        """Count and log (throttled per reason) something worth a WARN that did not drop the input.

        E.g. a rejected ground estimate (the last good one was used), a clock jump, an odometry jump.
        """
        count = self._count("events", reason)
        self._logger(reason).warning(f"{message} ({reason}, {count} so far)", throttle_duration_sec=self._config.log_throttle)

    def unmatched(self, reason: str, message: str) -> None:
        """Count an input left unused by design (no log, no WARN): e.g. a 30 Hz camera's images that the
        approximate-time policy passes over for a 10 Hz lidar."""
        self._count("unmatched", reason)

    def internal_error(self, where: str, error: BaseException) -> None:
        """Count a bug hit while handling ``where`` and log it with its traceback (throttled)."""
        self._count("drops", "internal_error")
        text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
        self._logger("internal_error").error(
            f"internal error while handling {where} (message dropped, node keeps running; please report):\n{text}",
            throttle_duration_sec=self._config.log_throttle,
        )

    # reporting -----------------------------------------------------------------------------------
    def status(self) -> DiagnosticStatus:
        """The status of the period since the last call (resets the period counters)."""
        now = time.monotonic()
        with self._lock:
            window, self._window = self._window, _Counts()
            elapsed = max(now - self._window_start, 1e-9)
            self._window_start = now
            last_input = dict(self._last_input)
            total = self._total.copy()
        level, problems = DiagnosticStatus.OK, []
        window_drops = sum(window.drops.values())
        if window_drops:
            level = DiagnosticStatus.WARN
            problems.append(
                f"dropped {window_drops} in {elapsed:.1f} s ("
                + ", ".join(f"{r}: {n}" for r, n in sorted(window.drops.items()))
                + ")"
            )
        if window.events:
            level = DiagnosticStatus.WARN
            problems.append(", ".join(f"{r}: {n}" for r, n in sorted(window.events.items())))
        for name in self._expected:
            silent = now - last_input.get(name, self._started)
            if silent > self._config.stale_after:
                level = max(level, DiagnosticStatus.WARN)
                problems.append(f"no message on {name} for {silent:.1f} s")
        if window.drops.get("internal_error") or (window_drops and not window.processed):
            level = DiagnosticStatus.ERROR
        values = [KeyValue(key=f"rate {name} [Hz]", value=f"{window.received.get(name, 0) / elapsed:.2f}")
                  for name in sorted(set(self._expected) | set(window.received))]
        values += [KeyValue(key=f"published {topic} [Hz]", value=f"{n / elapsed:.2f}") for topic, n in sorted(window.published.items())]
        values += [
            KeyValue(key="processing time mean [ms]", value=f"{1000.0 * _mean_time(window):.3f}"),
            KeyValue(key="processing time max [ms]", value=f"{1000.0 * window.time_max:.3f}"),
            KeyValue(key="processing time mean since start [ms]", value=f"{1000.0 * _mean_time(total):.3f}"),
            KeyValue(key="processing time max since start [ms]", value=f"{1000.0 * total.time_max:.3f}"),
            KeyValue(key="processed since start", value=str(total.processed)),
            KeyValue(key="dropped since start", value=str(sum(total.drops.values()))),
        ]
        values += [KeyValue(key=f"drops {reason}", value=str(n)) for reason, n in sorted(total.drops.items())]
        values += [KeyValue(key=f"events {reason}", value=str(n)) for reason, n in sorted(total.events.items())]
        values += [KeyValue(key=f"unmatched {reason}", value=str(n)) for reason, n in sorted(total.unmatched.items())]
        values += [KeyValue(key=f"published since start {t}", value=str(n)) for t, n in sorted(total.published.items())]
        values += [KeyValue(key=f"received since start {name}", value=str(n)) for name, n in sorted(total.received.items())]
        values += [KeyValue(key=f"skipped since start {name}", value=str(n)) for name, n in sorted(total.skipped.items())]
        queue_lengths = getattr(self._node, "queue_lengths", None)
        if callable(queue_lengths):
            values += [KeyValue(key=f"queue {name}", value=str(n)) for name, n in sorted(queue_lengths().items())]
        return DiagnosticStatus(
            level=level,
            name=f"weedseg_ros: {self._node.get_fully_qualified_name()}",
            message="; ".join(problems) if problems else "ok",
            hardware_id="weedseg_ros",
            values=values,
        )

    def publish(self) -> None:
        """Publish the current status on ``/diagnostics``."""
        status = self.status()
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)


# --------------------------------------------------------------------------------------------------
# Node base class
# --------------------------------------------------------------------------------------------------


class WeedsegNode(Node):
    """An rclpy node with the shared weedseg parameters (``qos.*``, frames, ``diagnostics.*``).

    ``parameter_overrides`` (list of :class:`rclpy.parameter.Parameter`) and any other
    :class:`rclpy.node.Node` keyword (``cli_args``, ``namespace``, ``context``...) are passed through, so tests and
    the all-in-one process build nodes with their own parameters.
    """

    def __init__(self, node_name: str, *, parameter_overrides: Sequence[Parameter] | None = None, **node_kwargs: Any) -> None:
        super().__init__(node_name, parameter_overrides=list(parameter_overrides or []), **node_kwargs)
        self.qos_config: QosConfig = declare_config(self, QosConfig, "qos.")
        self.frames: FramesConfig = declare_config(self, FramesConfig)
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
                  expected: bool = True, heavy: bool = False) -> Any:
        """Subscribe :meth:`guarded` ``callback`` to ``topic``; an ``expected`` input's silence makes the status WARN.

        Topics are relative, so ``__ns`` namespaces the graph; diagnostics name an input by the topic it
        resolves to (namespace and remapping applied), the name ``ros2 topic list`` shows.  A ``heavy`` input
        keeps only the newest message while the node is busy (queue depth 1) when ``qos.newest_only`` is set.
        On every input the messages the queue replaced by newer ones (a busy node: a full queue of depth 1
        or ``qos.*depth``) are counted as ``skipped_while_busy`` from the gaps in the publisher's sequence
        numbers (one publisher per input is assumed: a new one restarts the count).
        """
        name = self.resolve_topic_name(topic)
        guarded = self._counting_skips(name, self.guarded(name, callback))
        if heavy and self.qos_config.newest_only:
            qos = QoSProfile(history=qos.history, depth=1, reliability=qos.reliability, durability=qos.durability)
        subscription = self.create_subscription(msg_type, topic, guarded, qos)
        if expected:
            self.diagnostics.expect_input(name)
        return subscription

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
            except (_rclpy.InvalidHandle, _rclpy.RCLError) as err:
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
        except _rclpy.InvalidHandle:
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
        """Overrides given to this node that match no declared parameter (typos in the parameter file)."""
        overrides = getattr(self, "_parameter_overrides", {}) or {}
        return sorted(name for name in overrides if not self.has_parameter(name))

    def warn_unknown_parameters(self) -> None:
        """Log a warning naming every override that this node does not declare."""
        unknown = self.unknown_parameters()
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameter(s) {unknown}: check the parameter file")

    def log_ready(self) -> None:
        """One start-up line with the (remapped) topics, so a wrong remap shows at once."""
        inputs = sorted({s.topic_name for s in self.subscriptions})
        outputs = sorted({p.topic_name for p in self.publishers} - {"/rosout", "/parameter_events", graph.topic("diagnostics")})
        self.get_logger().info(f"ready: subscribed to {', '.join(inputs)}; publishing {', '.join(outputs)}")


# --------------------------------------------------------------------------------------------------
# main()
# --------------------------------------------------------------------------------------------------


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
    except _rclpy.RCLError:
        if executor.context.ok():
            raise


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
    except (_rclpy.RCLError, ConfigError) as err:  # e.g. an unparsable --params-file or bad --ros-args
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
        except (WeedsegError, ParameterException, _rclpy.RCLError) as err:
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
            pass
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
