"""Field paths into ROS messages: checked against the message definitions, then compiled.

A path is dot-separated field names, each optionally indexed: ``pose.pose.position.x``,
``transforms[0].transform.rotation.w``, ``pose.covariance`` (a fixed-size array: all 36 numbers).
:func:`resolve` checks a path against a type's definition before any message is read (BAG-2),
and :func:`compile_getter` turns checked paths into one fast function per source.

A field may also be an encoding of what is not a number (the mapping's inline tables, spelled
here as the keys :func:`resolve` takes): ``len(P)`` the length of a sequence or string,
``P[a:b]`` a fixed slice of a variable (or fixed-size) array of numbers, ``vocab(P)`` a string's
index in the sorted vocabulary of the values the bag holds, ``hash(P,N)`` a string hashed into
``N`` buckets (CRC-32 of its UTF-8 bytes, stable across bags and processes). In a ``where`` path,
``[*]`` matches any element of a sequence or array.
"""

from __future__ import annotations

import operator
import re
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["FieldInfo", "compile_getter", "compile_match", "resolve", "vocabulary_of"]

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[(?:\d+|\*)\])*)")
_INDEX = re.compile(r"\[(\d+|\*)\]")
_LENGTH = re.compile(r"len\((.+)\)")
_VOCAB = re.compile(r"vocab\((.+)\)")
_HASH = re.compile(r"hash\((.+),(\d+)\)")
_SLICE = re.compile(r"(.+)\[(\d+):(\d+)\]")
_TEXT = frozenset({"string", "wstring"})
ANY = -1
"""The index step ``[*]`` (any element), in :attr:`FieldInfo.steps` of a ``where`` path."""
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
        base: the ROS base type at its end (``float64``, ``string``...); ``uint32`` for a
            length, vocabulary index or hash.
        encoding: ``""`` for the value itself, else ``"length"``, ``"slice"``, ``"vocab"`` or
            ``"hash"``.
        start: the first element of a slice.
        buckets: the buckets of a hash.
    """

    path: str
    steps: tuple[str | int, ...]
    size: int
    base: str
    encoding: str = ""
    start: int = 0
    buckets: int = 0

    @property
    def numeric(self) -> bool:
        return self.base in _NUMERIC

    @property
    def text(self) -> bool:
        """The field is a string (a ``where`` value for it must be a string)."""
        return self.base in _TEXT and self.size == 1 and not self.encoding

    @property
    def integer(self) -> bool:
        return self.base in _INTEGER and self.size == 1


def _attribute(name: str) -> str:
    from rosbags.typesys.base import normalize_fieldname

    return str(normalize_fieldname(name))


def _node(
    fielddefs: FieldDefs, msgtype: str, path: str
) -> tuple[tuple[str | int, ...], tuple[int, Any]] | str:
    """The steps of ``path`` into ``msgtype`` and the definition node it ends at."""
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
        for text in _INDEX.findall(index_text):
            if node[0] not in (_ARRAY, _SEQUENCE):
                return f"{name} is a {_describe(node)}, it cannot be indexed"
            inner, length = node[1]
            index = ANY if text == "*" else int(text)
            if node[0] == _ARRAY and index >= length:
                return f"{name} has {length} elements, index {index} is out of range"
            steps.append(index)
            node = inner
    return tuple(steps), node


def resolve(
    fielddefs: FieldDefs, msgtype: str, path: str, *, where: bool = False
) -> FieldInfo | str:
    """Check ``path`` (a field path, or an encoding key such as ``len(P)``) against
    ``msgtype``: its :class:`FieldInfo`, or what is wrong with it. Only a ``where`` path may
    hold ``[*]`` (any element)."""
    if not where and "[*]" in path:
        return f"{path}: [*] (any element) is for where conditions only"
    for pattern, encoding in ((_LENGTH, "length"), (_VOCAB, "vocab"), (_HASH, "hash")):
        if (match := pattern.fullmatch(path)) is not None:
            return _encoded(fielddefs, msgtype, path, match, encoding)
    if (match := _SLICE.fullmatch(path)) is not None:
        found = _node(fielddefs, msgtype, match[1])
        if isinstance(found, str):
            return found
        steps, node = found
        start, stop = int(match[2]), int(match[3])
        if node[0] not in (_ARRAY, _SEQUENCE) or node[1][0][0] != _BASE:
            return f"{match[1]} is a {_describe(node)}, not an array of numbers to slice"
        base = str(node[1][0][1][0])
        if base not in _NUMERIC:
            return f"{match[1]} is an array of {base}, not of numbers"
        if stop <= start:
            return f"the slice [{start}:{stop}] is empty"
        if node[0] == _ARRAY and stop > int(node[1][1]):
            return f"{match[1]} has {node[1][1]} elements, the slice [{start}:{stop}] is past it"
        return FieldInfo(path, steps, stop - start, base, "slice", start)
    found = _node(fielddefs, msgtype, path)
    if isinstance(found, str):
        return found
    steps, node = found
    if node[0] == _BASE:
        return FieldInfo(path, tuple(steps), 1, str(node[1][0]))
    if node[0] == _ARRAY and node[1][0][0] == _BASE:
        base = str(node[1][0][1][0])
        return FieldInfo(path, tuple(steps), int(node[1][1]), base)
    if node[0] == _SEQUENCE:
        return (
            f"{path} is a variable-length sequence; index one element ({path}[0]), take a "
            f"slice ({{ slice = {path!r}, start = 0, stop = N }}) or its length "
            f"({{ length = {path!r} }})"
        )
    if node[0] == _NAME:
        sub = fielddefs.get(node[1])
        names = ", ".join(n for n, _ in sub[1]) if sub else "?"
        return f"{path} is a message ({node[1]}), not a number; name one of its fields: {names}"
    return f"{path} is a {_describe(node)}, not a number"


def _encoded(
    fielddefs: FieldDefs, msgtype: str, key: str, match: re.Match[str], encoding: str
) -> FieldInfo | str:
    path = match[1]
    found = _node(fielddefs, msgtype, path)
    if isinstance(found, str):
        return found
    steps, node = found
    if ANY in steps:
        return f"{path}: [*] is for where conditions only"
    is_text = node[0] == _BASE and str(node[1][0]) in _TEXT
    if encoding == "length":
        if node[0] not in (_ARRAY, _SEQUENCE) and not is_text:
            return f"{path} is a {_describe(node)}, it has no length"
        return FieldInfo(key, steps, 1, "uint32", "length")
    if not is_text:
        return f"{path} is a {_describe(node)}, not a string to encode"
    buckets = int(match[2]) if encoding == "hash" else 0
    if encoding == "hash" and buckets < 1:
        return f"{path}: a hash needs buckets >= 1"
    return FieldInfo(key, steps, 1, "uint32", encoding, buckets=buckets)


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


def _value(info: FieldInfo, vocabulary: Mapping[str, int] | None) -> Callable[[Any], Any]:
    walk = _walker(info.steps)
    if info.encoding == "length":
        return lambda message: len(walk(message))
    if info.encoding == "slice":
        start, stop = info.start, info.start + info.size

        def cut(message: Any) -> Any:
            values = walk(message)
            if len(values) < stop:
                raise IndexError(info.path)
            return values[start:stop]

        return cut
    if info.encoding == "hash":
        buckets = info.buckets
        return lambda message: zlib.crc32(str(walk(message)).encode("utf-8")) % buckets
    if info.encoding == "vocab":
        index = vocabulary or {}
        return lambda message: index[walk(message)]
    return walk


def vocabulary_of(info: FieldInfo, messages: Sequence[Any]) -> dict[str, int]:
    """The vocabulary of a ``vocab(P)`` field: each distinct value ``messages`` hold, numbered
    in sorted order from 0."""
    walk = _walker(info.steps)
    return {value: number for number, value in enumerate(sorted({walk(m) for m in messages}))}


def compile_getter(
    infos: Sequence[FieldInfo], vocabularies: Mapping[str, Mapping[str, int]] | None = None
) -> Callable[[Any], list[float]]:
    """One function from a message to the numbers of ``infos``, flattened, in order
    (``vocabularies``: the vocabulary of each ``vocab(P)`` field, by its path).

    The function raises ``IndexError`` when an indexed sequence of the message is too short.
    """
    if all(i.size == 1 and not i.encoding for i in infos) and all(
        all(isinstance(s, str) for s in i.steps) for i in infos
    ):
        if len(infos) == 1:
            single = operator.attrgetter(".".join(map(str, infos[0].steps)))
            return lambda message: [single(message)]
        several = operator.attrgetter(*(".".join(map(str, i.steps)) for i in infos))
        return lambda message: list(several(message))
    vocabularies = vocabularies or {}
    walkers = [
        (_value(i, vocabularies.get(i.path)), i.size if i.encoding != "slice" else -1)
        for i in infos
    ]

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
    tests = [(info.steps, value) for info, value in conditions]

    def match(message: Any) -> bool:
        return all(_holds(message, steps, value) for steps, value in tests)

    return match


def _holds(value: Any, steps: Sequence[str | int], wanted: object) -> bool:
    """Whether the value at ``steps`` is ``wanted`` (any element, at a ``[*]`` step)."""
    for number, step in enumerate(steps):
        if step == ANY:
            return any(_holds(item, steps[number + 1 :], wanted) for item in value)
        if isinstance(step, int):
            if step >= len(value):
                return False
            value = value[step]
        else:
            value = getattr(value, step)
    return bool(value == wanted)
