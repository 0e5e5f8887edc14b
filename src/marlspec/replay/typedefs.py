"""Type definitions that override a bag's own: ``.msg`` files, or the typestore's (BAG-11).

A bag's definitions normally win (they describe its bytes), but some bags store stubs: the
sqlite3 copy of rosbag2's ``talker`` test bag defines ``rcl_interfaces/msg/Log`` as
``uint8 level`` while its messages are full ``Log`` messages. :class:`TypeChoice` names the
definitions that win instead: ``.msg`` files (``marlspec replay --types FILE_OR_DIR``; the type
name comes from the path, ``pkg/msg/Name.msg``) and, with ``prefer_typestore``, the typestore's
(``--prefer-typestore``). Every type whose chosen definition differs from the bag's is reported
as a BAG-11 warning when a topic using it is read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ReplayError

__all__ = ["TypeChoice", "load_msg_files", "used_types"]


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
        raise ReplayError(f"--types {path}: no such file or directory")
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


def used_types(fielddefs: Mapping[str, Any], msgtype: str) -> set[str]:
    """``msgtype`` and every message type its fields use, nested ones included."""
    seen: set[str] = set()
    todo = [msgtype]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        definition = fielddefs.get(name)
        if definition is None:
            continue
        for _, field_node in definition[1]:
            node = field_node
            while node[0] in (3, 4):  # ARRAY, SEQUENCE: look at the element type
                node = node[1][0]
            if node[0] == 2:  # NAME: a nested message type
                todo.append(node[1])
    return seen
