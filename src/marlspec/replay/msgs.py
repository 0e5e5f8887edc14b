"""The message types of a marlspec recording, and their CDR encoding.

``marlspec_msgs/msg/Record`` carries one record of a run (the run header, a reset, a step, a
checkpoint) as the canonical encoding of its fields (:mod:`marlspec.replay.codec`);
``marlspec_msgs/msg/Event`` carries one event as its JSON trace line (the format
``marlspec check-trace`` reads). Their definitions are written into every recording (mcap schemas,
sqlite3 ``message_definitions``), so other tools can read the bags.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rosbags.interfaces.typing import Typesdict

__all__ = [
    "EVENT_MSG",
    "EVENT_TYPE",
    "RECORD_MSG",
    "RECORD_TYPE",
    "event_cdr",
    "marlspec_types",
    "record_cdr",
]

RECORD_TYPE = "marlspec_msgs/msg/Record"
RECORD_MSG = """\
# One record of a marlspec run: kind is run, reset, step or checkpoint.
string kind
# Episode and step indices (-1 where the record has none).
int64 episode
int64 step
# The record's fields in marlspec's canonical value encoding (marlspec.replay.codec).
uint8[] payload
"""

EVENT_TYPE = "marlspec_msgs/msg/Event"
EVENT_MSG = """\
# One trainer event as its JSON trace line, e.g. {"event": "before_step", "episode": 0, "step": 3}.
string line
"""

_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_I64X2 = struct.Struct("<qq")


def _pad(size: int, alignment: int) -> bytes:
    return b"\x00" * (-size % alignment)


def record_cdr(kind: str, episode: int | None, step: int | None, payload: bytes) -> bytes:
    """A ``marlspec_msgs/msg/Record`` in little-endian CDR (what rosbags would serialize)."""
    text = kind.encode("utf-8") + b"\x00"
    body = bytearray(_U32.pack(len(text)))
    body += text
    body += _pad(len(body), 8)
    body += _I64X2.pack(-1 if episode is None else episode, -1 if step is None else step)
    body += _U32.pack(len(payload))
    body += payload
    return _CDR_LE + bytes(body)


def event_cdr(line: str) -> bytes:
    """A ``marlspec_msgs/msg/Event`` in little-endian CDR."""
    text = line.encode("utf-8") + b"\x00"
    return _CDR_LE + _U32.pack(len(text)) + text


def marlspec_types() -> Typesdict:
    """The rosbags type definitions of both types (for ``Typestore.register``)."""
    from rosbags.typesys import get_types_from_msg

    types: Typesdict = {}
    types.update(get_types_from_msg(RECORD_MSG, RECORD_TYPE))
    types.update(get_types_from_msg(EVENT_MSG, EVENT_TYPE))
    return types
