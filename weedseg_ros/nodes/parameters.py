"""ROS parameters from config dataclasses.

:func:`declare_config` turns a frozen config dataclass (fields declared with
:func:`weedseg_ros.core.config.param`) into read-only ROS parameters with descriptors (description, range,
allowed values) and returns the validated config instance.  Parameters are read at start-up (read-only
descriptors): a node's core objects hold state that a live change would silently corrupt.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
import weakref
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter

from weedseg_ros.core.config import param_spec
from weedseg_ros.errors import ConfigError

__all__ = ["declare_config", "advanced_parameters"]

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


_UNGIVEN = object()


def _given_value(node: Node, name: str) -> Any:
    """The value given for ``name`` (parameter file, ``-p``, ``parameter_overrides``), or ``_UNGIVEN``.

    rclpy has no public accessor for the overrides: the name is declared dynamically typed (which takes the
    override), read, and undeclared again.
    """
    node.declare_parameter(name, None, ParameterDescriptor(dynamic_typing=True))
    try:
        parameter = node.get_parameter(name)
        return _UNGIVEN if parameter.type_ == Parameter.Type.NOT_SET else parameter.value
    finally:
        node.undeclare_parameter(name)


def _coerce(value: Any, ptype: Parameter.Type) -> Any:
    """A given value made to fit the declared type where that is lossless.

    rclpy refuses an integer (``1``) for a double parameter and types an empty list as a byte array; both are
    what people write in YAML, so they are converted (an empty list is returned as ``[]`` to declare by type).
    """
    if ptype == Parameter.Type.DOUBLE and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if ptype == Parameter.Type.DOUBLE_ARRAY and isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        return [float(v) for v in value]
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return list(value)
    return value


#: The parameters each node declared from ``advanced`` config fields.
_ADVANCED: weakref.WeakKeyDictionary[Node, set[str]] = weakref.WeakKeyDictionary()


def advanced_parameters(node: Node) -> frozenset[str]:
    """The parameters ``node`` declared from fields marked ``advanced`` (expert settings:
    ``config/advanced.yaml`` lists them, ``config/weedseg.yaml`` does not)."""
    return frozenset(_ADVANCED.get(node, ()))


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


def declare_config(node: Node, config_class: type[ConfigT], prefix: str = "") -> ConfigT:
    """Declare one read-only ROS parameter per field of ``config_class`` and return the validated config.

    Parameter ``f"{prefix}{field}"`` gets the field's default, its description and range (descriptor),
    tuples become typed arrays (an empty default is declared by type, never as ``[]``), nested config
    dataclasses become ``f"{prefix}{field}."`` sub-parameters; fields marked ``advanced`` are recorded
    (:func:`advanced_parameters`).  Raises :class:`ConfigError` naming the parameter when a value has the wrong
    type or is out of range.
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
        annotation = _strip_optional(hints.get(field.name, Any))
        if dataclasses.is_dataclass(annotation):
            values[field.name] = declare_config(node, annotation, f"{name}.")
            continue
        default = field.default
        if default is dataclasses.MISSING and field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
        ptype = _parameter_type(field, hints.get(field.name, Any))
        descriptor = _descriptor(name, ptype, field)
        unset = default is None or default is dataclasses.MISSING or (isinstance(default, tuple) and not default)
        initial = ptype if unset else (list(default) if isinstance(default, tuple) else default)
        given = _given_value(node, name)
        constraints = f"{', ' + descriptor.additional_constraints if descriptor.additional_constraints else ''}"
        if given is not _UNGIVEN:
            given = _coerce(given, ptype)
            if given == []:
                initial, default = ptype, ()  # an empty array: declared by type, the value empty
            elif Parameter.Type.from_parameter_value(given) != ptype:
                raise ConfigError(f"node '{node.get_name()}': parameter '{name}' ({ptype.name.lower()}{constraints}) "
                                  f"was rejected: {given!r} is not a {ptype.name.lower()}")
            else:
                initial = given
        try:
            node.declare_parameter(name, initial, descriptor, ignore_override=True)
        except ParameterException as err:
            raise ConfigError(
                f"node '{node.get_name()}': parameter '{name}' ({ptype.name.lower()}{constraints}) was rejected: {err}"
            ) from err
        if param_spec(field).advanced:
            _ADVANCED.setdefault(node, set()).add(name)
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
