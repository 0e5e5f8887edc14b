"""Vectorized decoding of messages with strings and sequences, one layout group at a time.

A ``nav_msgs/Odometry`` has no fixed layout (its frame ids are strings), yet every message of
an ``/odom`` topic usually has the same one: the same frame ids, so the same string lengths,
so every number at the same offset. Where the lengths and counts of a message (each string's
and each sequence's 32-bit length prefix) are those of another, the two share a layout: the
positions rosbags reads are a function of those prefixes alone. So a topic is split into
groups of one layout each, found from a sample message, and each group decodes with one
``np.frombuffer`` over a structured dtype (:mod:`~marlspec.replay.fastcdr` does the same for
types without strings).

Nothing is decoded differently from rosbags, and nothing rosbags refuses is accepted:

- a group's layout is checked against rosbags itself: its sample message is deserialized by
  the typestore and every field of the layout must hold the very bytes rosbags decoded (so a
  walk that placed a field where rosbags does not is caught, never trusted);
- every message of a group has the sample's length prefixes (checked in the table), its size
  within CDR's padding of the layout's, the little-endian CDR header, a NUL after each string,
  and strings that are valid UTF-8 (each distinct value decoded once);
- anything else (big-endian data, bools, wide strings, more than :data:`MAX_GROUPS` layouts, a
  message that fits no layout) gives ``None``: the topic goes through rosbags, which decodes it
  or raises for the finding.

The walk of a sample does work in proportion to its bytes, never to what it claims: a sequence
whose count of elements, each at least its minimal CDR size (a ``Point32`` 12 bytes, a string
5, a sequence its 4-byte count, a message 1 as rosbags counts it), cannot fit in the bytes left
gives ``None`` before one element is placed (28 bytes claiming 2**31 points would otherwise
place three fields per point), and so does a fixed array (its count comes from the definition)
or a nesting deeper than :data:`~marlspec.replay.typedefs.MAX_NESTING`.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .fastcdr import SIZES
from .typedefs import MAX_NESTING

__all__ = ["MAX_GROUPS", "Group", "layout_groups"]

MAX_GROUPS = 16
"""Layouts per topic beyond which the topic goes through rosbags (strings that vary)."""

_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_U32 = struct.Struct("<I")
_HEADER = b"\x00\x01"  # CDR little-endian


@dataclass(frozen=True, slots=True)
class Group:
    """Messages of one topic that share a layout.

    Attributes:
        positions: where the messages are in the topic (its replay order), ascending.
        table: the messages as one structured array, fields named by their dotted paths
            (``transforms[0].transform.translation.x``; arrays of numbers as one field).
        texts: every string field of the layout: path -> length in bytes (an empty string has
            no field in ``table``).
    """

    positions: npt.NDArray[np.int64]
    table: np.ndarray
    texts: Mapping[str, int]


class _Layout:
    __slots__ = ("fields", "lengths", "nuls", "size", "texts")

    def __init__(self) -> None:
        self.fields: list[tuple[str, Any, int]] = []
        self.texts: dict[str, tuple[int, int]] = {}  # path -> (offset, bytes)
        self.lengths: list[tuple[int, int]] = []  # (offset, value) of every length prefix
        self.nuls: list[int] = []
        self.size = 0

    def dtype(self) -> np.dtype[Any]:
        names, formats, offsets = [], [], []
        for path, fmt, offset in self.fields:
            names.append(path)
            formats.append(fmt)
            offsets.append(offset)
        for path, (offset, size) in self.texts.items():
            if size:
                names.append(path)
                formats.append(("u1", (size,)))
                offsets.append(offset)
        for number, (offset, _) in enumerate(self.lengths):
            names.append(f"\0length{number}")
            formats.append("<u4")
            offsets.append(offset)
        for number, offset in enumerate(self.nuls):
            names.append(f"\0nul{number}")
            formats.append("u1")
            offsets.append(offset)
        return np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": self.size}
        )


class _Walk:
    """Places every field of a type in one message body (the CDR payload after its header)."""

    def __init__(
        self,
        fielddefs: Mapping[str, Any],
        body: bytes,
        max_sequence: int,
        least: dict[str, int] | None = None,
    ) -> None:
        self.fielddefs = fielddefs
        self.body = body
        self.max_sequence = max_sequence
        self.layout = _Layout()
        self.least = {} if least is None else least  # type -> its fewest bytes (shareable)
        self.depth = 0

    def _u32(self, pos: int) -> int | None:
        if pos + 4 > len(self.body):
            return None
        value: int = _U32.unpack_from(self.body, pos)[0]
        self.layout.lengths.append((pos, value))
        return value

    def message(self, msgtype: str, prefix: str, pos: int) -> int | None:
        definition = self.fielddefs.get(msgtype)
        if definition is None or self.depth >= MAX_NESTING:
            return None
        self.depth += 1
        for name, node in definition[1]:
            at = self.node(node, f"{prefix}{name}", pos)
            if at is None:
                return None
            pos = at
        self.depth -= 1
        return pos

    def fewest(self, node: Any, depth: int = 0) -> int:
        """The fewest bytes ``node`` takes in CDR (padding left out): a lower bound on its size
        in any message rosbags decodes."""
        kind, desc = node
        if kind == _BASE:
            base = desc[0]
            return SIZES[base][1] if base in SIZES else {"string": 5, "bool": 1}.get(base, 4)
        if kind == _ARRAY:
            return int(desc[1]) * self.fewest(desc[0], depth)
        if kind == _NAME:
            known = self.least.get(desc)
            if known is None:
                self.least[desc] = 0  # while it is summed: 0 bounds any type from below
                definition = self.fielddefs.get(desc)
                known = (
                    0
                    if definition is None or depth >= MAX_NESTING
                    else sum(self.fewest(n, depth + 1) for _, n in definition[1])
                )
                self.least[desc] = known
            return known
        return 4  # a sequence: its count

    def node(self, node: Any, path: str, pos: int) -> int | None:
        kind, desc = node
        if kind == _NAME:
            return self.message(desc, f"{path}.", pos)
        if kind == _BASE:
            if desc[0] == "string":
                return self.string(path, pos)
            if desc[0] not in SIZES:  # bool, wstring: not taken apart here
                return None
            fmt, size = SIZES[desc[0]]
            pos += -pos % size
            self.layout.fields.append((path, fmt, pos))
            return pos + size
        if kind in (_ARRAY, _SEQUENCE):
            sub, length = desc
            count = int(length)
            if kind == _SEQUENCE:
                pos += -pos % 4
                found = self._u32(pos)
                if found is None or found > self.max_sequence or (count and found > count):
                    return None
                count, pos = found, pos + 4
            if count and count * max(1, self.fewest(sub)) > len(self.body) - pos:
                return None  # more elements than the bytes left can hold: rosbags refuses it
            return self.elements(sub, path, count, pos)
        return None

    def elements(self, sub: Any, path: str, count: int, pos: int) -> int | None:
        if sub[0] == _BASE and sub[1][0] in SIZES:
            if count == 0:
                return pos
            fmt, size = SIZES[sub[1][0]]
            pos += -pos % size
            self.layout.fields.append((path, (fmt, (count,)), pos))
            return pos + size * count
        for index in range(count):
            at = self.node(sub, f"{path}[{index}]", pos)
            if at is None:
                return None
            pos = at
        return pos

    def string(self, path: str, pos: int) -> int | None:
        pos += -pos % 4
        length = self._u32(pos)
        if length is None or length < 1 or pos + 4 + length > len(self.body):
            return None
        self.layout.texts[path] = (pos + 4, length - 1)
        self.layout.nuls.append(pos + 3 + length)
        return pos + 4 + length


def _steps(path: str) -> list[str | int]:
    steps: list[str | int] = []
    for part in path.split("."):
        name, _, rest = part.partition("[")
        steps.append(name)
        while rest:
            index, _, rest = rest.partition("]")
            steps.append(int(index))
            rest = rest.removeprefix("[")
    return steps


def _at(message: Any, path: str) -> Any:
    value = message
    for step in _steps(path):
        value = value[step] if isinstance(step, int) else getattr(value, step)
    return value


def _agrees(layout: _Layout, row: np.ndarray, reference: Any) -> bool:
    """Whether every field of ``row`` holds what rosbags decoded into ``reference``."""
    try:
        for path, _, _ in layout.fields:
            mine = row[path]
            theirs = np.asarray(_at(reference, path), dtype=mine.dtype)
            if theirs.shape != mine.shape or theirs.tobytes() != mine.tobytes():
                return False
        for path, (_, size) in layout.texts.items():
            text = _at(reference, path)
            mine_bytes = row[path].tobytes() if size else b""
            if not isinstance(text, str) or text.encode() != mine_bytes:
                return False
    except (AttributeError, IndexError, TypeError, ValueError):
        return False
    return True


def _valid(layout: _Layout, table: np.ndarray) -> npt.NDArray[np.bool_]:
    """Which rows have the layout's length prefixes and a NUL after every string."""
    ok = np.ones(len(table), dtype=bool)
    for number, (_, value) in enumerate(layout.lengths):
        ok &= table[f"\0length{number}"] == value
    for number in range(len(layout.nuls)):
        ok &= table[f"\0nul{number}"] == 0
    return ok


def _utf8(layout: _Layout, table: np.ndarray) -> bool:
    for path, (_, size) in layout.texts.items():
        if not size:
            continue
        rows = np.ascontiguousarray(table[path]).view(np.dtype((np.void, size))).ravel()
        for value in set(rows.tolist()):  # each distinct string once
            try:
                bytes(value).decode()
            except UnicodeDecodeError:
                return False
    return True


def layout_groups(
    payloads: Sequence[bytes],
    msgtype: str,
    fielddefs: Mapping[str, Any],
    deserialize: Any,
    max_sequence: int,
) -> list[Group] | None:
    """The messages split into layout groups, or ``None`` when rosbags must decode them.

    Args:
        payloads: the topic's serialized messages, in replay order.
        msgtype: their type.
        fielddefs: the typestore's definitions.
        deserialize: the typestore's ``deserialize_cdr`` (each group's sample is checked
            against it).
        max_sequence: the typestore's ``max_sequence_length``.
    """
    if not payloads or any(data[:2] != _HEADER for data in payloads):
        return None
    sizes = np.fromiter((len(data) for data in payloads), dtype=np.int64, count=len(payloads))
    left = np.arange(len(payloads), dtype=np.int64)
    groups: list[Group] = []
    least: dict[str, int] = {}
    while len(left):
        if len(groups) == MAX_GROUPS:
            return None
        first = int(left[0])
        walk = _Walk(fielddefs, payloads[first][4:], max_sequence, least)
        end = walk.message(msgtype, "", 0)
        layout = walk.layout
        if end is None or not (layout.fields or layout.texts or layout.lengths):
            return None
        layout.size = end
        fits = left[(sizes[left] >= end + 4) & (sizes[left] <= end + 7)]
        table = np.frombuffer(
            b"".join([payloads[i][4 : 4 + end] for i in fits.tolist()]), dtype=layout.dtype()
        )
        ok = _valid(layout, table)
        if not len(fits) or fits[0] != first or not ok[0]:  # the sample must fit its layout
            return None
        try:
            reference = deserialize(payloads[first], msgtype)
        except Exception:  # rosbags refuses the sample: let rosbags report it
            return None
        if not _agrees(layout, table[0], reference):
            return None
        table = table[ok]
        if not _utf8(layout, table):
            return None
        positions = fits[ok]
        groups.append(Group(positions, table, {p: s for p, (_, s) in layout.texts.items()}))
        left = np.setdiff1d(left, positions, assume_unique=True)
    return groups
