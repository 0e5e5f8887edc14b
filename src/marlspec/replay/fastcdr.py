"""Vectorized decoding of fixed-layout messages (no strings, no sequences) straight from CDR.

Small robot messages (``Pose2D``, ``Twist``, ``Point``, ``Float64``, ``UInt64``...) have one
layout for every message, so a whole topic decodes with one ``np.frombuffer`` over a numpy
structured dtype that places each field where CDR puts it (little-endian, each primitive aligned
to its size from the start of the payload). The numbers are the very bytes rosbags would decode,
so the replay is the same either way; any message that does not fit the layout (big-endian,
another length) makes the topic fall back to rosbags. A definition no message can fit (a layout
of :data:`MAX_FIXED_SIZE` bytes or more: a fixed array of billions; one nested deeper than
:data:`~marlspec.replay.typedefs.MAX_NESTING`, or that contains itself) has no fixed layout.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .typedefs import MAX_NESTING

__all__ = ["MAX_FIXED_SIZE", "SIZES", "fixed_layout", "frombuffer_messages"]

MAX_FIXED_SIZE = 2**31 - 1
"""Bytes from which a type has no fixed layout (numpy's dtypes take no array of more elements,
and no fixed-layout message of that size is ever recorded)."""

SIZES: dict[str, tuple[str, int]] = {
    "byte": ("u1", 1),
    "char": ("u1", 1),
    "octet": ("u1", 1),
    "int8": ("i1", 1),
    "uint8": ("u1", 1),
    "int16": ("<i2", 2),
    "uint16": ("<u2", 2),
    "int32": ("<i4", 4),
    "uint32": ("<u4", 4),
    "int64": ("<i8", 8),
    "uint64": ("<u8", 8),
    "float32": ("<f4", 4),
    "float64": ("<f8", 8),
}
"""numpy format and size of each primitive CDR type with a fixed size (bool excluded: any byte
but 0 and 1 would decode differently)."""
_SIZES = SIZES
_BASE, _NAME, _ARRAY = 1, 2, 3


def _place(
    fielddefs: Mapping[str, Any],
    msgtype: str,
    prefix: str,
    offset: int,
    out: list[tuple[str, Any, int]],
    depth: int = 1,
) -> int | None:
    definition = fielddefs.get(msgtype)
    if definition is None or depth > MAX_NESTING:
        return None
    for name, node in definition[1]:
        path = f"{prefix}{name}"
        kind, desc = node
        if kind == _NAME:
            end = _place(fielddefs, desc, f"{path}.", offset, out, depth + 1)
            if end is None:
                return None
            offset = end
        elif kind == _BASE and desc[0] in _SIZES:
            fmt, size = _SIZES[desc[0]]
            offset += -offset % size
            out.append((path, fmt, offset))
            offset += size
        elif kind == _ARRAY and desc[0][0] == _BASE and desc[0][1][0] in _SIZES:
            fmt, size = _SIZES[desc[0][1][0]]
            offset += -offset % size
            out.append((path, (fmt, (int(desc[1]),)), offset))
            offset += size * int(desc[1])
        else:  # strings, sequences, bools, arrays of messages: no fixed layout
            return None
    return offset


def fixed_layout(fielddefs: Mapping[str, Any], msgtype: str) -> np.dtype[Any] | None:
    """A structured dtype of ``msgtype``'s CDR payload (fields named by their dotted paths), or
    ``None`` when the type has no fixed layout. An empty message has none either, nor one of
    :data:`MAX_FIXED_SIZE` bytes or more."""
    fields: list[tuple[str, Any, int]] = []
    size = _place(fielddefs, msgtype, "", 0, fields)
    if size is None or not fields or size >= MAX_FIXED_SIZE:
        return None
    return np.dtype(
        {
            "names": [f[0] for f in fields],
            "formats": [f[1] for f in fields],
            "offsets": [f[2] for f in fields],
            "itemsize": size,
        }
    )


def frombuffer_messages(payloads: Sequence[bytes], layout: np.dtype[Any]) -> np.ndarray | None:
    """Every message decoded into one structured array, or ``None`` when one does not fit."""
    size = layout.itemsize
    header = b"\x00\x01"
    parts = []
    for data in payloads:
        if not (size + 4 <= len(data) <= size + 7) or data[:2] != header:
            return None
        parts.append(data[4 : 4 + size])
    return np.frombuffer(b"".join(parts), dtype=layout)
