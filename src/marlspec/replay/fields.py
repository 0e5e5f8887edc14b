"""Field paths into ROS messages: checked against the message definitions, then compiled.

A path is dot-separated field names, each optionally indexed: ``pose.pose.position.x``,
``transforms[0].transform.rotation.w``, ``pose.covariance`` (a fixed-size array: all 36 numbers).
:func:`resolve` checks a path against a type's definition before any message is read (BAG-2),
and :func:`compile_getter` turns checked paths into one fast function per source.
"""

from __future__ import annotations

import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FieldInfo", "compile_getter", "compile_match", "resolve"]

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")
_INDEX = re.compile(r"\[(\d+)\]")
_NUMERIC = frozenset(
    {
        "bool",
        "byte",
        "char",
        "octet",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "float32",
        "float64",
    }
)
_INTEGER = _NUMERIC - {"float32", "float64"}

# rosbags' Nodetype values (rosbags.interfaces.Nodetype), kept here so this module needs no import
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4

FieldDefs = Mapping[str, Any]
"""A typestore's ``fielddefs``: type name -> (constants, [(field name, (node type, desc))])
(rosbags' nested literal types are more than this module needs, hence ``Any``)."""


@dataclass(frozen=True, slots=True)
class FieldInfo:
    """What a checked path names.

    Attributes:
        path: the path as written.
        steps: attribute names (as the message classes spell them) and indices, in order.
        size: how many numbers it yields (1 for a scalar, n for a fixed-size array).
        base: the ROS base type at its end (``float64``, ``string``...).
    """

    path: str
    steps: tuple[str | int, ...]
    size: int
    base: str

    @property
    def numeric(self) -> bool:
        return self.base in _NUMERIC

    @property
    def integer(self) -> bool:
        return self.base in _INTEGER and self.size == 1


def _attribute(name: str) -> str:
    from rosbags.typesys.base import normalize_fieldname

    return str(normalize_fieldname(name))


def resolve(fielddefs: FieldDefs, msgtype: str, path: str) -> FieldInfo | str:
    """Check ``path`` against ``msgtype``: its :class:`FieldInfo`, or what is wrong with it."""
    steps: list[str | int] = []
    current = msgtype
    node: tuple[int, Any] = (_NAME, msgtype)
    parts = path.split(".")
    for number, part in enumerate(parts):
        match = _STEP.fullmatch(part)
        if match is None:
            return f"{part!r} is not a field name with optional [index]"
        name, index_text = match.groups()
        if node[0] != _NAME:
            return f"{'.'.join(parts[:number])} is a {_describe(node)}, it has no field {name!r}"
        current = node[1]
        definition = fielddefs.get(current)
        if definition is None:
            return f"type {current} has no definition"
        fields = dict(definition[1])
        if name not in fields:
            names = ", ".join(fields) or "none"
            return f"{current} has no field {name!r} (its fields: {names})"
        steps.append(_attribute(name))
        node = fields[name]
        for index in (int(i) for i in _INDEX.findall(index_text)):
            if node[0] not in (_ARRAY, _SEQUENCE):
                return f"{name} is a {_describe(node)}, it cannot be indexed"
            inner, length = node[1]
            if node[0] == _ARRAY and index >= length:
                return f"{name} has {length} elements, index {index} is out of range"
            steps.append(index)
            node = inner
    if node[0] == _BASE:
        return FieldInfo(path, tuple(steps), 1, str(node[1][0]))
    if node[0] == _ARRAY and node[1][0][0] == _BASE:
        base = str(node[1][0][1][0])
        return FieldInfo(path, tuple(steps), int(node[1][1]), base)
    if node[0] == _SEQUENCE:
        return f"{path} is a variable-length sequence; index one element, e.g. {path}[0]"
    if node[0] == _NAME:
        sub = fielddefs.get(node[1])
        names = ", ".join(n for n, _ in sub[1]) if sub else "?"
        return f"{path} is a message ({node[1]}), not a number; name one of its fields: {names}"
    return f"{path} is a {_describe(node)}, not a number"


def _describe(node: tuple[int, Any]) -> str:
    kind, desc = node
    if kind == _BASE:
        return str(desc[0])
    if kind == _NAME:
        return f"message ({desc})"
    if kind == _ARRAY:
        return f"fixed-size array of {_describe(desc[0])}"
    return f"sequence of {_describe(desc[0])}"


def _walker(steps: tuple[str | int, ...]) -> Callable[[Any], Any]:
    if all(isinstance(s, str) for s in steps):
        getter: Callable[[Any], Any] = operator.attrgetter(".".join(map(str, steps)))
        return getter

    def walk(message: Any) -> Any:
        value = message
        for step in steps:
            value = value[step] if isinstance(step, int) else getattr(value, step)
        return value

    return walk


def compile_getter(infos: Sequence[FieldInfo]) -> Callable[[Any], list[float]]:
    """One function from a message to the numbers of ``infos``, flattened, in order.

    The function raises ``IndexError`` when an indexed sequence of the message is too short.
    """
    if all(i.size == 1 for i in infos) and all(
        all(isinstance(s, str) for s in i.steps) for i in infos
    ):
        if len(infos) == 1:
            single = operator.attrgetter(".".join(map(str, infos[0].steps)))
            return lambda message: [single(message)]
        several = operator.attrgetter(*(".".join(map(str, i.steps)) for i in infos))
        return lambda message: list(several(message))
    walkers = [(_walker(i.steps), i.size) for i in infos]

    def get(message: Any) -> list[float]:
        values: list[float] = []
        for walk, size in walkers:
            value = walk(message)
            if size == 1:
                values.append(value)
            else:
                values.extend(np.asarray(value, dtype=np.float64).ravel().tolist())
        return values

    return get


def compile_match(
    conditions: Sequence[tuple[FieldInfo, str | int | float | bool]],
) -> Callable[[Any], bool] | None:
    """A predicate for the ``where`` conditions of a source (``None`` when there are none)."""
    if not conditions:
        return None
    tests = [(_walker(info.steps), value) for info, value in conditions]

    def match(message: Any) -> bool:
        try:
            return all(walk(message) == value for walk, value in tests)
        except IndexError:
            return False

    return match
