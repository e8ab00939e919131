"""Declarative, validated configuration dataclasses.

Every core class receives a frozen dataclass whose fields are declared with :func:`param`.  The metadata
(description, numeric range, allowed choices) serves three purposes at once: validation in
``__post_init__`` (via :func:`validate`), ROS parameter descriptors in the node shells, and documentation.
So a range is written once and enforced identically offline and on the robot.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

from weedseg_ros.errors import ConfigError

__all__ = ["param", "validate", "ParamSpec", "param_spec", "replace", "config_from_mapping", "flatten_parameters"]


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """What a field of a config dataclass promises: used for validation and ROS descriptors."""

    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[Any, ...] | None = None
    advanced: bool = False


def param(
    default: Any,
    description: str,
    *,
    min: float | None = None,  # noqa: A002 - mirrors the ROS descriptor wording
    max: float | None = None,  # noqa: A002
    choices: Sequence[Any] | None = None,
    advanced: bool = False,
) -> Any:
    """Declare a config field with its description and allowed values.

    ``advanced``: an expert setting (an algorithm's internals, a queue size) whose default suits every robot;
    it is still a parameter, listed in ``config/advanced.yaml`` rather than in the user's ``config/weedseg.yaml``.
    """
    spec = ParamSpec(description, min, max, tuple(choices) if choices is not None else None, advanced)
    if isinstance(default, (list, dict)):
        raise TypeError("use a tuple for sequence defaults so the config stays immutable")
    return dataclasses.field(default=default, metadata={"weedseg": spec})


def param_spec(field: dataclasses.Field) -> ParamSpec:
    """The :class:`ParamSpec` of a dataclass field (a bare spec if declared without :func:`param`)."""
    return field.metadata.get("weedseg", ParamSpec(description=field.name))


def _check_number(name: str, value: Any, spec: ParamSpec) -> None:
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{name}={value!r} is not finite")
        if spec.min is not None and value < spec.min:
            raise ConfigError(f"{name}={value!r} is below its minimum {spec.min!r}")
        if spec.max is not None and value > spec.max:
            raise ConfigError(f"{name}={value!r} is above its maximum {spec.max!r}")


def validate(config: Any) -> None:
    """Check types, ranges and choices of every field of ``config``; raise :class:`ConfigError`."""
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        spec = param_spec(field)
        default = field.default
        name = f"{type(config).__name__}.{field.name}"
        if default is not dataclasses.MISSING and default is not None:
            expected = type(default)
            if expected is float and isinstance(value, int) and not isinstance(value, bool):
                # A YAML/CLI integer for a float field is accepted and stored as float.
                object.__setattr__(config, field.name, float(value))
                value = float(value)
            elif expected is bool and not isinstance(value, bool):
                raise ConfigError(f"{name}={value!r} must be a bool")
            elif expected is tuple and isinstance(value, list):
                object.__setattr__(config, field.name, tuple(value))
                value = tuple(value)
            elif not isinstance(value, expected):
                raise ConfigError(f"{name}={value!r} must be of type {expected.__name__}")
        if spec.choices is not None and value not in spec.choices:
            raise ConfigError(f"{name}={value!r} is not one of {list(spec.choices)}")
        if isinstance(value, tuple):
            for item in value:
                _check_number(name, item, spec)
        else:
            _check_number(name, value, spec)


def replace(config: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that re-validates (frozen configs are changed only through this)."""
    return dataclasses.replace(config, **changes)


def config_from_mapping(
    config_class: type,
    values: Mapping[str, Any],
    prefix: str = "",
    *,
    where: str = "",
) -> Any:
    """Build ``config_class`` from flat parameter ``values`` named ``f"{prefix}{field}"``.

    The offline twin of the node shells' parameter declaration: the same names (nested config dataclasses
    as ``f"{prefix}{field}."``), the same validation; missing names keep their
    defaults, lists become tuples.  :class:`ConfigError` names the parameter (and ``where`` it came from).
    """
    import typing

    hints = typing.get_type_hints(config_class)
    kwargs: dict[str, Any] = {}
    for field in dataclasses.fields(config_class):
        if not field.init:
            continue
        name = f"{prefix}{field.name}"
        annotation = hints.get(field.name)
        if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
            kwargs[field.name] = config_from_mapping(annotation, values, f"{name}.", where=where)
            continue
        if name in values:
            value = values[name]
            kwargs[field.name] = tuple(value) if isinstance(value, list) else value
    try:
        return config_class(**kwargs)
    except ConfigError as err:
        origin = f" ({where})" if where else ""
        raise ConfigError(f"parameters {prefix or ''}*{origin}: {err}") from err
    except TypeError as err:
        raise ConfigError(f"parameters {prefix or ''}*: {err}") from err


def flatten_parameters(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """ROS 2 parameter-file nesting (``odometry: {max_age: 1.0}``) as flat dotted names."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, f"{name}."))
        else:
            flat[name] = value
    return flat
