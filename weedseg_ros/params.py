"""ROS 2 parameter files read as rcl reads them, and the user errors rcl lets pass silently.

The offline tools run the nodes' core objects on the parameter files the nodes get, so they read them as
rcl does: each section name as written is a *slot*, slots apply in the order their names first appear over
all files (a repeated section merges into its slot), nested names join with ``/``, and ``1e-3`` is a double.
Two user errors pass rcl silently and are refused here, online (:func:`weedseg_ros.nodes.run.run_nodes`) and
offline: a later file giving a value of another type than an earlier one (rcl keeps the earlier one: ``[0, 0,
1, 0, 0, 0]`` then ``[0.3, 0.0, ...]`` leaves the integers) and a list mixing integers and doubles (rcl
refuses the whole file with a parser message, as it does for a section name that is no node name: both are
refused offline too).  :meth:`ParameterFiles.misplaced` finds a section such as
``colouriser:`` that misses the node in a namespace.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import yaml

from weedseg_ros.errors import ConfigError

__all__ = ["section_matches_node", "ParameterFiles", "params_files_in"]

_SECTION_TOKEN = re.compile(r"\*\*?|[A-Za-z_][A-Za-z0-9_]*")  # a node name token, * or ** (as rcl checks them)
#: rclpy reads a parameter's value from the first of these its variant holds.
_TYPE_ORDER = ("bool", "int", "float", "str", "bool[]", "int[]", "float[]", "str[]")


def section_matches_node(section: str, node_fqn: str) -> bool:
    """Whether a parameter file section applies to the node ``node_fqn`` (``/namespace/name``), as in rcl.

    A section is a fully qualified node name, ``/`` prepended if missing (``pose_corrector`` is the node in
    the root namespace only), where ``/*`` stands for one name token and ``/**`` for any number of them:
    ``/**`` is every node, ``/**/pose_corrector`` that node in any namespace.
    """
    pattern = section if section.startswith("/") else "/" + section
    regex = re.escape(pattern).replace(r"/\*\*", r"(?:/[^/]+)*").replace(r"/\*", r"/[^/]+")
    return re.fullmatch(regex, node_fqn) is not None


class _Entries(list):
    """A YAML mapping as its ``(key, value)`` entries in file order, repeated keys kept (rcl merges them)."""


class _RclLoader(yaml.SafeLoader):
    """SafeLoader with mappings as :class:`_Entries` and rcl's doubles in exponent notation."""

    def construct_mapping(self, node: Any, deep: bool = False) -> _Entries:
        if not isinstance(node, yaml.MappingNode):
            raise yaml.constructor.ConstructorError(None, None, f"expected a mapping, found {node.id}", node.start_mark)
        return _Entries((self.construct_object(k, deep=True), self.construct_object(v, deep=True)) for k, v in node.value)


_RclLoader.add_constructor("tag:yaml.org,2002:map", lambda loader, node: loader.construct_mapping(node))
_RclLoader.add_implicit_resolver(  # 1e-3, 2E+5: doubles in rcl (and YAML 1.2), strings in YAML 1.1
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def _flat(entries: _Entries, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Parameter entries as ``(dotted name, value)`` (``odometry: {max_age: 1.0}`` is ``odometry.max_age``)."""
    for key, value in entries:
        if isinstance(value, _Entries):
            yield from _flat(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def _sections(entries: Any, where: str, parent: str = "") -> Iterator[tuple[str, list[tuple[str, Any]]]]:
    """``(slot name, [(parameter, value), ...])`` in file order, nested node names joined as rcl joins them
    (``/**: {pose_corrector: {ros__parameters: ...}}`` is the slot ``/**/pose_corrector``)."""
    if not isinstance(entries, _Entries):
        raise ConfigError(f"{where}: {parent or 'the file'} does not hold node sections (rcl refuses the file)")
    for key, body in entries:
        text = str(key)
        if text == "ros__parameters":
            if not isinstance(body, _Entries):
                raise ConfigError(f"{where}: section {parent} has ros__parameters that are not a mapping")
            yield parent, list(_flat(body))
            continue
        tokens = (text[1:] if text.startswith("/") and not parent else text).split("/")
        if len(tokens) > 1 and tokens[-1] == "" and isinstance(body, _Entries) and "ros__parameters" not in (
                str(k) for k, _ in body):
            tokens = tokens[:-1]  # a parent of nested sections may end in '/'
        if not all(_SECTION_TOKEN.fullmatch(token) for token in tokens):  # e.g. pose-corrector
            raise ConfigError(f"{where}: {text!r} is not a node name or pattern (rcl refuses the whole file)")
        yield from _sections(body, where, text if not parent else parent.rstrip("/") + "/" + text)


def _kind(value: Any, where: str, name: str) -> str:
    """The rcl parameter type of a YAML value; :class:`ConfigError` for a list of mixed types."""
    if isinstance(value, (list, tuple)):
        kinds = {_kind(v, where, name) for v in value}
        if len(kinds) > 1 or any(k.endswith("[]") for k in kinds):
            raise ConfigError(f"{where}: {name} is a list of mixed types {sorted(kinds)} (rcl refuses the whole "
                              "file; write every number of a double list with a decimal point)")
        return f"{kinds.pop()}[]" if kinds else "[]"
    for kind, types in (("bool", bool), ("int", int), ("float", float), ("str", str)):
        if isinstance(value, types):
            return kind
    raise ConfigError(f"{where}: {name} holds a {type(value).__name__}, which is no parameter type")


def _read(path: str | Path) -> Any:
    try:
        return yaml.load(Path(path).read_text(), Loader=_RclLoader) or _Entries()  # noqa: S506 - a SafeLoader
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"cannot read parameter file {path}: {err}") from err


@dataclasses.dataclass(frozen=True)
class ParameterFiles:
    """Parameter files read once: every section in file order as ``(file, slot, [(name, value, kind)])``."""

    sections: tuple[tuple[str, str, tuple[tuple[str, Any, str], ...]], ...]

    @classmethod
    def read(cls, files: Sequence[str | Path]) -> ParameterFiles:
        """Read ``files`` in order; :class:`ConfigError` for an unreadable file or a mixed list."""
        return cls(tuple(
            (str(file), section, tuple((name, value, _kind(value, str(file), name)) for name, value in params))
            for file in files for section, params in _sections(_read(file), str(file))
        ))

    def slots(self, nodes: Iterable[str] | None = None) -> dict[str, dict[str, Any]]:
        """Parameter values by slot name, slots in rcl's order, each value the one rclpy reads.

        A later value of another type, which rcl silently ignores, raises :class:`ConfigError` in the slots
        that apply to one of ``nodes`` (fully qualified names; None: every slot) -- not in another node's
        section of a shared robot file.
        """
        nodes = None if nodes is None else list(nodes)
        by_kind: dict[str, dict[str, dict[str, Any]]] = {}  # slot -> parameter -> kind -> newest value of that kind
        newest: dict[tuple[str, str], tuple[str, str]] = {}  # (slot, parameter) -> (kind, file) of the last write
        for file, section, params in self.sections:
            slot = by_kind.setdefault(section, {})
            for name, value, kind in params:
                slot.setdefault(name, {})[kind] = value
                newest[(section, name)] = (kind, file)
        out: dict[str, dict[str, Any]] = {}
        for section, params in by_kind.items():
            applies = nodes is None or any(section_matches_node(section, node) for node in nodes)
            values = out.setdefault(section, {})
            for name, kinds in params.items():
                kept = min(kinds, key=lambda k: _TYPE_ORDER.index(k) if k in _TYPE_ORDER else len(_TYPE_ORDER))
                last, where = newest[(section, name)]
                if kept != last and last != "[]" and applies:
                    raise ConfigError(
                        f"{where}: {section} {name} is written as {last} {kinds[last]!r} after an earlier "
                        f"{kept} {kinds[kept]!r}: rcl keeps the {kept} and silently ignores it -- write the same "
                        "type in every file (doubles with a decimal point)")
                values[name] = kinds[kept]
        return out

    def misplaced(self, nodes: Mapping[str, str]) -> list[tuple[str, str]]:
        """``(node name, message)`` for each section named after one of ``nodes`` (name -> fully qualified
        name) that does not reach it: ``colouriser:`` is the root namespace's node, so a graph started in
        ``/robot1`` would silently run without it."""
        found = []
        for file, section, _ in self.sections:
            name = section.rstrip("/").rsplit("/", 1)[-1]
            fqn = nodes.get(name)
            if fqn is not None and not section_matches_node(section, fqn):
                found.append((name, f"section {section!r} of {file} does not apply to this node ({fqn}): it is for "
                                    f"{'/' + section.lstrip('/')} only; write /**/{name} (any namespace) or {fqn}"))
        return found


def params_files_in(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths of a command line's ``--ros-args`` blocks, in order."""
    files, inside = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            inside = True
        elif arg == "--":
            inside = False
        elif inside and arg == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files
