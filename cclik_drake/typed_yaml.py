"""YAML files loaded into dataclasses with pydrake, with one-line errors naming file, line, field.

:func:`load_typed_yaml` reads the file itself (so a missing, unreadable, empty or binary
file is reported like any other input file), loads it with
``pydrake.common.yaml.yaml_load_typed`` and, when that fails, walks the YAML node tree
against the dataclass schema to say *where* the problem is: the line, the dotted field
(``clik.rate``), what was expected and, for an unknown key, the close matches among the
valid keys. Drake's own message is kept when the walk finds nothing more precise.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from os import PathLike
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_load_typed

from cclik_drake.exceptions import InputFileError
from cclik_drake.motion.clip import read_text_file

__all__ = ["load_typed_yaml", "read_yaml_mapping"]

_STR = "tag:yaml.org,2002:str"
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
_BOOL = "tag:yaml.org,2002:bool"


def _compose(text: str, path: str | PathLike[str]) -> yaml.Node | None:
    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        line = None if mark is None else mark.line + 1
        problem = getattr(error, "problem", None) or str(error).splitlines()[0]
        raise InputFileError(path, f"invalid YAML: {problem}", line=line) from None


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _kind(node: yaml.Node) -> str:
    if isinstance(node, yaml.MappingNode):
        return "a mapping"
    if isinstance(node, yaml.SequenceNode):
        return "a list"
    if node.tag == "tag:yaml.org,2002:null":
        return "nothing (null)"
    return repr(node.value)


def _parses(value: str, convert) -> bool:
    try:
        convert(value)
    except ValueError:
        return False
    return True


def _scalar_problem(node: yaml.Node, kind: type) -> str | None:
    """What is wrong with ``node`` as a ``kind`` value (None: acceptable)."""
    expected = {float: "a number", int: "an integer", bool: "true or false",
                str: "a string"}[kind]
    if not isinstance(node, yaml.ScalarNode):
        return f"expected {expected}, got {_kind(node)}"
    tag, value = node.tag, node.value
    ok = {
        float: tag in (_INT, _FLOAT) or (tag == _STR and _parses(value, float)),
        int: tag in (_INT, _FLOAT) or (tag == _STR and _parses(value, float)),
        bool: tag == _BOOL,
        str: tag == _STR,
    }[kind]
    return None if ok else f"expected {expected}, got {_kind(node)}"


def _find_problem(node: yaml.Node, schema: Any, where: str) -> tuple[int, str, str] | None:
    """First ``(line, field, message)`` where ``node`` does not fit ``schema``, or None."""
    field = where or "(root)"
    if dataclasses.is_dataclass(schema):
        if not isinstance(node, yaml.MappingNode):
            return _line(node), field, (f"expected a mapping of {schema.__name__} fields, got "
                                        f"{_kind(node)}")
        # The field's own type where it is a real one: Drake reads it, and a field whose
        # choices grow at run time (``clik.method``) keeps them there.
        hints = typing.get_type_hints(schema)
        hints.update({f.name: f.type for f in dataclasses.fields(schema)
                      if not isinstance(f.type, str)})
        names = [f.name for f in dataclasses.fields(schema)]
        for key_node, value_node in node.value:
            key = str(key_node.value)
            child = f"{where}.{key}" if where else key
            if key not in names:
                close = difflib.get_close_matches(key, names, n=3, cutoff=0.6)
                hint = f"close matches: {', '.join(close)}; " if close else ""
                return _line(key_node), child, (f"unknown key {key!r}; {hint}valid keys of "
                                                f"{schema.__name__}: {', '.join(names)}")
            problem = _find_problem(value_node, hints[key], child)
            if problem is not None:
                return problem
        return None
    origin = typing.get_origin(schema)
    if origin is list:
        if isinstance(node, yaml.MappingNode):
            return _line(node), field, f"expected a list, got {_kind(node)}"
        if isinstance(node, yaml.SequenceNode):
            (item,) = typing.get_args(schema)
            for k, item_node in enumerate(node.value):
                problem = _find_problem(item_node, item, f"{where}[{k}]")
                if problem is not None:
                    return problem
        return None
    if origin is dict:
        if not isinstance(node, yaml.MappingNode):
            return _line(node), field, f"expected a mapping, got {_kind(node)}"
        _, value_type = typing.get_args(schema)
        for key_node, value_node in node.value:
            problem = _find_problem(value_node, value_type, f"{where}.{key_node.value}")
            if problem is not None:
                return problem
        return None
    if schema in (float, int, bool, str):
        problem = _scalar_problem(node, schema)
        return None if problem is None else (_line(node), field, problem)
    if origin in (typing.Union, types.UnionType):
        return _union_problem(node, typing.get_args(schema), where)
    return None


def _union_problem(node: yaml.Node, choices: tuple, where: str
                   ) -> tuple[int, str, str] | None:
    """:func:`_find_problem` for a Union of dataclasses chosen by YAML tag (the class
    name; untagged: the first), as ``yaml_load_typed`` chooses."""
    classes = [c for c in choices if dataclasses.is_dataclass(c)]
    if not classes or not isinstance(node, yaml.MappingNode):
        return None  # a scalar choice: left to Drake's message
    if node.tag.startswith("!"):
        chosen = [c for c in classes if c.__name__ == node.tag[1:]]
        if not chosen:
            tags = ", ".join(f"!{c.__name__}" for c in classes[1:])
            return _line(node), where or "(root)", (
                f"unknown tag {node.tag}; expected one of {tags}, or no tag "
                f"({classes[0].__name__})")
        return _find_problem(node, chosen[0], where)
    return _find_problem(node, classes[0], where) if classes[0] is choices[0] else None


def _child(root: yaml.Node, name: str) -> yaml.Node | None:
    for key_node, value_node in root.value:
        if str(key_node.value) == name:
            return value_node
    return None


def read_yaml_mapping(path: str | PathLike[str], what: str, *, allow_empty: bool = True
                      ) -> tuple[str, yaml.MappingNode]:
    """Read a YAML file whose root must be a mapping.

    Args:
        path: The file.
        what: What the file is, for messages.
        allow_empty: Accept an empty mapping (``{}``).

    Returns:
        ``(text, root node)``.

    Raises:
        InputFileError: Missing, unreadable, empty, binary or invalid YAML, or the root is
            not a mapping (or an empty one when not allowed).
    """
    text = read_text_file(path, what)
    root = _compose(text, path)
    if not isinstance(root, yaml.MappingNode) or not (root.value or allow_empty):
        got = "nothing" if root is None else _kind(root)
        raise InputFileError(path, f"expected a mapping at the top of the {what}, got {got}",
                             line=None if root is None else _line(root))
    return text, root


def load_typed_yaml(path: str | PathLike[str], *, schema: type, what: str,
                    child_name: str | None = None, defaults: Any = None) -> Any:
    """Load ``path`` (or its top-level key ``child_name``) as a ``schema`` dataclass.

    Args:
        path: The YAML file.
        schema: The dataclass to load (its field types drive the error locator).
        what: What the file is, for messages (e.g. ``"scenario YAML file"``).
        child_name: Load this top-level key instead of the root.
        defaults: Start from this value (see ``yaml_load_typed``).

    Raises:
        InputFileError: One line naming the file and, where known, the line and the dotted
            field, and what was expected.
    """
    path = Path(path)
    text, root = read_yaml_mapping(path, what)
    node, prefix = root, ""
    if child_name is not None:
        node = _child(root, child_name)
        if node is None:
            names = ", ".join(str(k.value) for k, _ in root.value)
            raise InputFileError(path, f"no top-level key {child_name!r}; the file has: "
                                 f"{names}", field=child_name)
        prefix = child_name
    try:
        return yaml_load_typed(schema=schema, data=text, child_name=child_name,
                               defaults=defaults)
    except Exception as exc:  # noqa: BLE001 - Drake raises several types; located below
        problem = _find_problem(node, schema, "")
        if problem is not None:
            line, field, message = problem
            dotted = f"{prefix}.{field}" if prefix and field != "(root)" else (prefix or field)
            raise InputFileError(path, message, line=line, field=dotted) from None
        message = str(exc).splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputFileError(path, message, field=child_name) from None
