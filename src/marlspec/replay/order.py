"""The replay order of a bag's messages: chronological, with ties broken by the data alone.

Messages replay sorted by ``(log time, stamp, topic, serialized bytes)`` (spec BAG-9), where a
message's **stamp** is its ``header.stamp`` in nanoseconds when its type has a top-level
``header`` (``std_msgs/msg/Header``), and its log time otherwise. Log time comes first, so the
stamp only orders messages logged at the same instant: a recorder that logs a burst of odometry
in one callback replays it in the order the robot measured it. The topic and the bytes break
the remaining ties and depend on nothing but the data, so a bag, its copy in the other storage
and a copy that wrote ties in another order replay identically.

A bag without ties in log time is sorted by log time alone, and no stamp is read.

A log time is rosbag2's ``int64`` nanoseconds; one beyond it (an mcap stores a ``uint64``) has
no place in the order and is a BAG-1 finding.
"""

from __future__ import annotations

import bisect
import struct
from collections.abc import Callable, Mapping
from typing import Any

from marlspec.checks.findings import Finding
from marlspec.errors import ContractViolation

__all__ = ["StampReader", "chronological", "stamp_reader"]

Message = tuple[int, str, bytes]

StampReader = Callable[[bytes], int | None]
"""The header stamp (ns) of a message's CDR bytes, or ``None`` when it cannot be read."""

_HEADER = "std_msgs/msg/Header"
_LE = struct.Struct("<iI")
_BE = struct.Struct(">iI")
_INT64 = (-(2**63), 2**63 - 1)  # rosbag2's log times: rcutils_time_point_value_t, ns


def _first_field_stamp(data: bytes) -> int | None:
    """``header.stamp`` of a message whose first field is the header: two 32-bit integers right
    after the 4-byte CDR encapsulation header (byte 1 odd: little endian)."""
    if len(data) < 12:
        return None
    sec, nanosec = (_LE if data[1] & 1 else _BE).unpack_from(data, 4)
    return int(sec) * 1_000_000_000 + int(nanosec)


def stamp_reader(
    fielddefs: Mapping[str, Any], msgtype: str, decode: Callable[[bytes, str], Any]
) -> StampReader | None:
    """How to read the header stamp of ``msgtype``'s messages; ``None`` for a type without a
    top-level ``header`` field of type ``std_msgs/msg/Header``."""
    definition = fielddefs.get(msgtype)
    if definition is None:
        return None
    fields = list(definition[1])
    names = [name for name, _ in fields]
    if "header" not in names:
        return None
    node = fields[names.index("header")][1]
    if node[0] != 2 or node[1] != _HEADER:  # 2: a nested message type (rosbags Nodetype.NAME)
        return None
    if names[0] == "header":
        return _first_field_stamp

    def decoded_stamp(data: bytes) -> int | None:
        try:
            stamp = decode(data, msgtype).header.stamp
            return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        except Exception:  # a message that does not decode: BAG-1 when it is decoded for use
            return None

    return decoded_stamp


def chronological(
    messages: list[Message], readers: Mapping[str, StampReader | None]
) -> list[Message]:
    """``messages`` (any order) sorted by ``(log time, stamp, topic, bytes)``.

    ``readers`` gives each topic's :class:`StampReader` (``None``, or a topic not in it: the
    type has no header, and the stamp is the log time).

    Raises:
        ContractViolation: BAG-1 for a log time outside ``int64`` (rosbag2 writes none).
    """
    messages.sort()  # (log time, topic, bytes): the order wherever log times differ
    if messages and (messages[0][0] < _INT64[0] or messages[-1][0] > _INT64[1]):
        _refuse_log_times(messages)
    n = len(messages)
    i = 0
    out: list[Message] | None = None
    while i < n:
        t = messages[i][0]
        j = i + 1
        while j < n and messages[j][0] == t:
            j += 1
        if j - i > 1:
            if out is None:
                out = messages[:i]
            out += sorted(messages[i:j], key=lambda m: _tie_key(m, readers))
        elif out is not None:
            out.append(messages[i])
        i = j
    return messages if out is None else out


def _refuse_log_times(messages: list[Message]) -> None:
    """BAG-1 for the log times of sorted ``messages`` that ``int64`` does not hold."""
    low = bisect.bisect_left(messages, _INT64[0], key=lambda m: m[0])
    high = bisect.bisect_right(messages, _INT64[1], key=lambda m: m[0])
    outside = messages[:low] + messages[high:]
    first = outside[0]
    raise ContractViolation(
        [
            Finding(
                "BAG-1",
                f"{len(outside)} message(s) have a log time beyond rosbag2's int64 ns "
                f"({_INT64[0]} to {_INT64[1]}), the first on {first[1]} at {first[0]} ns: "
                "a storage rosbag2 does not write (an mcap log time is a uint64)",
            )
        ]
    )


def _tie_key(message: Message, readers: Mapping[str, StampReader | None]) -> tuple[int, str, bytes]:
    reader = readers.get(message[1])
    stamp = None if reader is None else reader(message[2])
    return (message[0] if stamp is None else stamp, message[1], message[2])
