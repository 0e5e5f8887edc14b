"""Type definitions that override a bag's own: ``.msg`` files, or the typestore's (BAG-11).

A bag's definitions normally win (they describe its bytes), but some bags store stubs: the
sqlite3 copy of rosbag2's ``talker`` test bag defines ``rcl_interfaces/msg/Log`` as
``uint8 level`` while its messages are full ``Log`` messages. :class:`TypeChoice` names the
definitions that win instead: ``.msg`` files (``marlspec replay --types FILE_OR_DIR``; the type
name comes from the path, ``pkg/msg/Name.msg``) and, with ``prefer_typestore``, the typestore's
(``--prefer-typestore``). Every type whose chosen definition differs from the bag's is reported
as a BAG-11 warning when a topic using it is read.

:func:`nesting_problem` says why a parsed definition still cannot be used (BAG-3): a type that
contains itself, or message types nested more than :data:`MAX_NESTING` deep.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ReplayError, missing_path

__all__ = ["MAX_NESTING", "TypeChoice", "load_msg_files", "nesting_problem", "used_types"]

MAX_NESTING = 100
"""The most message types a replayed type may nest, itself included (``A`` holding a ``B``
holding a ``C``: 3). Decoding takes a few Python frames per level, here and in rosbags; real
ROS 2 types nest fewer than 10."""

_ARRAY, _SEQUENCE, _NAME = 3, 4, 2  # rosbags Nodetype


@dataclass(frozen=True, slots=True)
class TypeChoice:
    """Which definitions override the bag's.

    Attributes:
        files: ``.msg`` files, or directories searched for them (``pkg/msg/Name.msg``).
        prefer_typestore: the typestore's definitions win over the bag's.
    """

    files: tuple[Path, ...] = ()
    prefer_typestore: bool = False

    @property
    def active(self) -> bool:
        """Whether anything overrides the bag's definitions."""
        return bool(self.files) or self.prefer_typestore


def _type_name(file: Path) -> str:
    parts = file.parts
    if file.suffix != ".msg" or len(parts) < 3 or parts[-2] != "msg" or not file.stem:
        raise ReplayError(
            f"--types {file}: a message definition must be a file pkg/msg/Name.msg "
            "(the type name comes from its path)"
        )
    return f"{parts[-3]}/msg/{file.stem}"


def _msg_files(path: Path) -> list[Path]:
    if not path.exists():
        raise ReplayError(f"--types {missing_path(path)}")
    if path.is_file():
        return [path]
    files = sorted(p for p in path.rglob("*.msg") if p.is_file())
    if not files:
        raise ReplayError(f"--types {path}: no .msg file in the directory")
    return files


def load_msg_files(paths: tuple[Path, ...]) -> dict[str, Any]:
    """The rosbags field definitions of every ``.msg`` file under ``paths``.

    Raises:
        ReplayError: a path that does not exist, a file not named ``pkg/msg/Name.msg``, a
            definition that cannot be read or does not parse, a type defined twice.
    """
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    origin: dict[str, Path] = {}
    for path in paths:
        for file in _msg_files(path):
            name = _type_name(file)
            if name in origin:
                raise ReplayError(f"--types: {name} is defined twice ({origin[name]}, {file})")
            try:
                text = file.read_text(encoding="utf-8")
            except (OSError, UnicodeDecodeError) as err:
                raise ReplayError(f"--types {file}: cannot read it: {err}") from err
            try:
                parsed = get_types_from_msg(text, name)
            except Exception as err:  # rosbags raises several kinds for a bad definition
                first = str(err).strip().splitlines()[:1] or [type(err).__name__]
                raise ReplayError(f"--types {file}: does not parse: {first[0][:200]}") from err
            origin[name] = file
            types[name] = parsed[name]
    return types


def _nested(fielddefs: Mapping[str, Any], msgtype: str) -> Iterator[str]:
    """The message types ``msgtype``'s own fields are (or hold arrays and sequences of), in
    field order; none for a type without a definition."""
    definition = fielddefs.get(msgtype)
    if definition is None:
        return
    for _, field_node in definition[1]:
        node = field_node
        while node[0] in (_ARRAY, _SEQUENCE):  # look at the element type
            node = node[1][0]
        if node[0] == _NAME:
            yield node[1]


def used_types(fielddefs: Mapping[str, Any], msgtype: str) -> set[str]:
    """``msgtype`` and every message type its fields use, nested ones included."""
    seen: set[str] = set()
    todo = [msgtype]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        todo.extend(_nested(fielddefs, name))
    return seen


def nesting_problem(fielddefs: Mapping[str, Any], msgtype: str) -> str | None:
    """Why no message of ``msgtype`` can be decoded although every type it uses is defined:
    a type that contains itself (directly, or through other types, arrays or sequences: ROS 2
    has no recursive messages, and rosbags' decoder recurses without end on one), or a nesting
    deeper than :data:`MAX_NESTING`. ``None`` when neither.

    One depth-first walk over the types, without recursion (a definition may nest thousands of
    distinct types), each type's subtree height kept once it is done.
    """
    height: dict[str, int] = {}  # types done: the most types nested in one, itself included
    path = [msgtype]  # the types being walked, outermost first
    below = [0]  # the highest subtree found so far under each type of ``path``
    todo = [_nested(fielddefs, msgtype)]
    while todo:
        child = next(todo[-1], None)
        if child is None:  # every field of path[-1] walked
            todo.pop()
            done = path.pop()
            height[done] = below.pop() + 1
            if below:
                below[-1] = max(below[-1], height[done])
            continue
        if child in path:
            cycle = " -> ".join([*path[path.index(child) :], child])
            return f"{child} contains itself ({cycle}): ROS 2 messages cannot be recursive"
        if child in height:
            below[-1] = max(below[-1], height[child])
        else:
            path.append(child)
            below.append(0)
            todo.append(_nested(fielddefs, child))
        if len(path) + below[-1] > MAX_NESTING:
            return (
                f"{msgtype} nests message types more than {MAX_NESTING} deep "
                f"({' -> '.join(path[:3])} -> ...): marlspec decodes at most {MAX_NESTING}"
            )
    return None
