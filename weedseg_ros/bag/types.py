"""Message types: the rclpy class of a ``"pkg/msg/Type"`` name, and the definitions and RIHS01 hashes a
recording stores for each topic (the bundled Jazzy type store, extended from the rclpy classes on demand)."""

from __future__ import annotations

import importlib
import re
import threading
from typing import Any

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from weedseg_ros.errors import BagError

__all__ = ["message_class", "msgtype_of", "CATALOGUE"]

_MSGTYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(msg|srv|action)/([A-Za-z][A-Za-z0-9_]*)$")


def message_class(msgtype: str) -> type:
    """The rclpy message class for ``"pkg/msg/Type"``, imported from the installed Python package."""
    match = _MSGTYPE_RE.match(msgtype) if isinstance(msgtype, str) else None
    if match is None:
        raise BagError(f"message type {msgtype!r} is not of the form 'package/msg/Type'")
    package, kind, name = match.groups()
    try:
        module = importlib.import_module(f"{package}.{kind}")
    except ImportError as err:
        raise BagError(
            f"unknown message type {msgtype!r}: Python package '{package}.{kind}' is not installed"
        ) from err
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(cls, "_fields_and_field_types"):
        raise BagError(f"unknown message type {msgtype!r}: '{package}.{kind}' has no message '{name}'")
    return cls


def msgtype_of(msg_or_class: Any) -> str:
    """``"pkg/msg/Type"`` of an rclpy message instance or class (from its generated module path)."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action") or not hasattr(cls, "_fields_and_field_types"):
        raise BagError(f"{cls.__module__}.{cls.__name__} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


_ROSIDL_TO_MSG = {
    "boolean": "bool",
    "octet": "byte",
    "float": "float32",
    "double": "float64",
    "long double": "float64",
}
_SEQUENCE_RE = re.compile(r"^sequence<(.+?)(?:,\s*(\d+))?>$")
_ARRAY_RE = re.compile(r"^(.+)\[(\d+)\]$")
_STRING_RE = re.compile(r"^(w?string)<(\d+)>$")


def _msg_field_type(rosidl_type: str, nested: set[str]) -> str:
    """One rclpy ``_fields_and_field_types`` entry in ``.msg`` syntax; collects nested type names."""
    if match := _SEQUENCE_RE.match(rosidl_type):
        element, bound = match.groups()
        suffix = f"[<={bound}]" if bound else "[]"
        return _msg_field_type(element, nested) + suffix
    if match := _ARRAY_RE.match(rosidl_type):
        return _msg_field_type(match.group(1), nested) + f"[{match.group(2)}]"
    if match := _STRING_RE.match(rosidl_type):
        return f"{match.group(1)}<={match.group(2)}"
    if "/" in rosidl_type:
        package, name = rosidl_type.split("/", 1)
        nested.add(f"{package}/msg/{name}")
        return rosidl_type
    return _ROSIDL_TO_MSG.get(rosidl_type, rosidl_type)


def _definition_from_rclpy(msgtype: str) -> dict[str, str]:
    """``.msg`` texts of ``msgtype`` and every type it nests, rebuilt from the rclpy classes' field lists.

    Used for types the bundled Jazzy type store does not know, so the recording still carries a
    message definition and a type hash (constants are not part of either field layout or RIHS01 hash).
    """
    texts: dict[str, str] = {}
    pending = [msgtype]
    while pending:
        name = pending.pop()
        if name in texts:
            continue
        cls = message_class(name)
        nested: set[str] = set()
        lines = [
            f"{_msg_field_type(field_type, nested)} {field}"
            for field, field_type in cls._fields_and_field_types.items()
        ]
        texts[name] = "\n".join(lines) + "\n" if lines else "uint8 structure_needs_at_least_one_member\n"
        pending.extend(sorted(nested - texts.keys()))
    return texts


class _TypeCatalogue:
    """Message definitions and RIHS01 hashes for the writer: Jazzy type store, extended on demand."""

    def __init__(self, base: Stores = Stores.ROS2_JAZZY) -> None:
        self._base = base
        self._lock = threading.Lock()
        self._store: Any = None

    def definition(self, msgtype: str) -> tuple[str, str]:
        """(message definition text, RIHS01 hash) of ``msgtype``; BagError for unknown types."""
        message_class(msgtype)  # must be importable: it is what write() serialises with
        with self._lock:
            if self._store is None:
                self._store = get_typestore(self._base)
            store = self._store
            if msgtype not in store.fielddefs:
                try:
                    types: dict[str, Any] = {}
                    for name, text in _definition_from_rclpy(msgtype).items():
                        if name not in store.fielddefs:
                            types.update(get_types_from_msg(text, name))
                    store.register(types)
                except TypesysError as err:
                    raise BagError(f"cannot build a message definition for {msgtype!r}: {err}") from err
            msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
            return msgdef, store.hash_rihs01(msgtype)


CATALOGUE = _TypeCatalogue()
"""The writers' shared catalogue."""
