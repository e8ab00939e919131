"""ROS 2 parameter files read as rcl reads them, for the offline tools.

The offline tools run the nodes' core objects without rcl, on the parameter files the nodes get; any
difference in reading them would make offline and online results disagree without a word.  rcl's parser
(``rcl_yaml_param_parser``) differs from plain ``yaml.safe_load`` in ways that matter here:

* **Sections are slots.**  Each section name, as written (``colouriser`` and ``/colouriser`` are two), is one
  slot, ordered by where the name first appears over *all* files; a node applies the slots matching its
  fully qualified name in that order.  Nested names are joined with ``/`` (``/**: {colouriser: ...}`` is the
  slot ``/**/colouriser``).  A repeated key merges into its slot, in one file or several.
* **Types stick.**  A slot keeps one value per parameter type; rclpy then reads the first set of bool, int,
  double, string, bool[], int[], double[], string[].  A later file giving ``1.5`` where an earlier one gave
  ``1`` is therefore ignored on the robot; the offline tools refuse such files (:class:`ConfigError`)
  instead of silently running with the value the robot does not have.
* **YAML 1.2-like scalars.**  ``1e-3`` is a double (PyYAML's YAML 1.1 reads a string), ``null`` and ``<<``
  are plain strings, aliases are refused.
* **Refused files.**  Section names that are not node names or patterns, keys beside ``ros__parameters``,
  sequences or scalars as section bodies, lists mixing types: rcl refuses the whole file, so do these.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import yaml

from weedseg_ros.errors import ConfigError

__all__ = ["section_matches_node", "parameter_file_sections", "load_parameter_file", "ParameterFiles",
           "params_files_in"]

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


class _RclLoader(yaml.SafeLoader):
    """SafeLoader with rcl's scalar typing, mappings as their entries (repeated keys kept) and no aliases."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, f"alias *{event.anchor}: rcl does not support aliases",
                                              event.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> _Entries:
        if not isinstance(node, yaml.MappingNode):
            raise yaml.constructor.ConstructorError(None, None, f"expected a mapping, found {node.id}", node.start_mark)
        return _Entries((self.construct_object(k, deep=True), self.construct_object(v, deep=True)) for k, v in node.value)

    def construct_yaml_map(self, node: Any) -> Iterator[_Entries]:
        yield self.construct_mapping(node)


class _Entries(list):
    """A YAML mapping as its ``(key, value)`` entries in file order, repeated keys kept (rcl reads them one by
    one: a repeated section merges into its slot, a repeated parameter is written twice)."""

    def flat(self, prefix: str = "") -> Iterator[tuple[str, Any]]:
        """Parameter entries as ``(dotted name, value)`` in file order (``odometry: {max_age: 1.0}`` is
        ``odometry.max_age``), repeats included."""
        for key, value in self:
            name = f"{prefix}{key}"
            if isinstance(value, _Entries):
                yield from value.flat(f"{name}.")
            else:
                yield name, value


_RclLoader.add_constructor("tag:yaml.org,2002:map", _RclLoader.construct_yaml_map)
_RclLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag not in ("tag:yaml.org,2002:null", "tag:yaml.org,2002:merge")]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_RclLoader.add_implicit_resolver(  # 1e-3, 2E+5: doubles in rcl (and YAML 1.2), strings in YAML 1.1
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def load_parameter_file(path: str | Path) -> list[tuple[Any, Any]]:
    """The YAML tree of a parameter file, typed as rcl types it; :class:`ConfigError` if rcl would refuse it."""
    path = Path(path)
    try:
        tree = yaml.load(path.read_text(), Loader=_RclLoader)  # noqa: S506 - a SafeLoader subclass
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"cannot read parameter file {path}: {err}") from err
    if tree is None or isinstance(tree, str):
        return _Entries()
    if not isinstance(tree, _Entries):
        raise ConfigError(f"parameter file {path} does not hold a mapping of node sections")
    return tree


def parameter_file_sections(entries: Sequence[tuple[Any, Any]], where: str, parent: str = "") -> Iterator[tuple[str, list]]:
    """``(slot name, [(parameter, value), ...])`` of a parameter file's entries (:func:`load_parameter_file`) in file order,
    nested node names joined as rcl joins them (``/**: {pose_corrector: {ros__parameters: ...}}`` is the slot
    ``/**/pose_corrector``)."""
    for key, body in entries:
        text = str(key)
        name = text if not parent else parent + ("" if parent.endswith("/") else "/") + text
        if not isinstance(body, _Entries):
            raise ConfigError(f"{where}: section {name!r} holds {type(body).__name__} {body!r}, not node sections or "
                              "ros__parameters (rcl refuses the whole file)")
        keys = [str(k) for k, _ in body]
        leaf = "ros__parameters" in keys
        tokens = (text[1:] if text.startswith("/") and not parent else text).split("/")
        if not leaf and len(tokens) > 1 and tokens[-1] == "":
            tokens = tokens[:-1]  # a parent of nested sections may end in '/'
        if not all(_SECTION_TOKEN.fullmatch(token) for token in tokens):
            raise ConfigError(f"{where}: {text!r} is not a node name or pattern (rcl refuses the whole file)")
        if not leaf:
            yield from parameter_file_sections(body, where, name)
            continue
        if set(keys) != {"ros__parameters"}:
            others = sorted(set(keys) - {"ros__parameters"})
            raise ConfigError(f"{where}: section {name!r} has {others} beside ros__parameters (rcl refuses the whole file)")
        for _, params in body:
            if not isinstance(params, _Entries):
                raise ConfigError(f"{where}: section {name} has ros__parameters that are not a mapping")
            yield name, list(params.flat())


def _kind(value: Any, where: str, name: str) -> str:
    """The rcl parameter type of a YAML value; :class:`ConfigError` for what rcl refuses."""
    if isinstance(value, (list, tuple)):
        kinds = {_kind(v, where, name) for v in value}
        if any(k.endswith("[]") for k in kinds) or len(kinds) > 1:
            raise ConfigError(f"{where}: {name} is a list of mixed types {sorted(kinds)} (rcl refuses the whole "
                              "file; write every number of a double list with a decimal point)")
        return f"{kinds.pop()}[]" if kinds else "[]"
    for kind, types in (("bool", bool), ("int", int), ("float", float), ("str", str)):
        if isinstance(value, types):
            return kind
    raise ConfigError(f"{where}: {name} holds a {type(value).__name__}, which is no parameter type")


@dataclasses.dataclass(frozen=True)
class ParameterFiles:
    """Parameter files read once: every section in file order as ``(file, slot, [(name, value, kind)])``."""

    sections: tuple[tuple[str, str, tuple[tuple[str, Any, str], ...]], ...]

    @classmethod
    def read(cls, files: Sequence[str | Path]) -> ParameterFiles:
        """Read ``files`` in order; :class:`ConfigError` for a file rcl refuses as a whole."""
        return cls(tuple(
            (str(file), section, tuple((name, value, _kind(value, str(file), name)) for name, value in params))
            for file in files for section, params in parameter_file_sections(load_parameter_file(file), str(file))
        ))

    def slots(self, nodes: Iterable[str] | None = None) -> dict[str, dict[str, Any]]:
        """Parameter values by slot name, slots in rcl's order (see the module docstring).

        A type change rcl would silently ignore raises :class:`ConfigError` in the slots that apply to one of
        ``nodes`` (fully qualified names; None: every slot) -- not in another node's section of a shared robot
        file.
        """
        nodes = None if nodes is None else list(nodes)
        slots: dict[str, dict[str, dict[str, Any]]] = {}  # slot -> parameter -> kind -> newest value of that kind
        last: dict[tuple[str, str], tuple[str, str]] = {}  # the newest write: (kind, file)
        for file, section, params in self.sections:
            slot = slots.setdefault(section, {})
            for name, value, kind in params:
                slot.setdefault(name, {})[kind] = value
                last[(section, name)] = (kind, file)
        out: dict[str, dict[str, Any]] = {}
        for section, params in slots.items():
            values = out.setdefault(section, {})
            applies = nodes is None or any(section_matches_node(section, node) for node in nodes)
            for name, by_kind in params.items():
                kept = min(by_kind, key=lambda k: _TYPE_ORDER.index(k) if k in _TYPE_ORDER else len(_TYPE_ORDER))
                newest, where = last[(section, name)]
                if kept != newest and newest != "[]" and applies:
                    raise ConfigError(
                        f"{where}: {section} {name} is written as {newest} {by_kind[newest]!r} after an earlier "
                        f"{kept} {by_kind[kept]!r}: rcl keeps the {kept} and silently ignores it -- write the same "
                        "type in every file (doubles with a decimal point)")
                values[name] = by_kind[kept]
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
