"""Which complete mcap files rosbags cannot read through their summary (marlspec then reads
their data section: :class:`~marlspec.replay.salvage.SalvagedReader`).

rosbags opens an mcap file from its summary section and misreads files that the MCAP
specification and rosbag2's own writer options allow:

- **no summary, or a summary without chunk indexes** (rosbag2's ``fastwrite`` preset): rosbags
  scans the data section in file order, refuses the bag when two messages are not in log-time
  order (MCAP does not require it: "Unindexed MCAP messages are not in timestamp order"), and
  never yields a message logged at 2**63 - 1 ns (its scan's end bound is exclusive);
- **chunk indexes without message indexes** (``noMessageIndex: true``: an empty
  ``message_index_offsets`` map, "no message index" in the MCAP specification): rosbags reads
  no message of such a chunk;
- **a summary that does not repeat the channels or schemas** (``noRepeatedChannels``,
  ``noRepeatedSchemas``): rosbags lists no topic, or gives a channel the type
  ``__schemaless__``;
- **a schema encoding rosbags does not know** (``protobuf``, ``jsonschema``, ``ros1msg``,
  ``flatbuffer``) on any channel of the file: rosbags refuses the whole file (``KeyError``).

:func:`mcap_shape` reads only the header record, the footer and the summary section (small
beside the data) to say which of these a file is, its profile, and whether the summary fails
its CRC (which the data-section read would not see).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from .mcapchunk import read_bytes

__all__ = ["ROSBAGS_SCHEMA_ENCODINGS", "McapShape", "mcap_shape"]

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = 9 + 20 + 8
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")

ROSBAGS_SCHEMA_ENCODINGS = frozenset({"ros2msg", "ros2idl", "omgidl", ""})
"""The schema encodings rosbags' mcap reader accepts (any other refuses the file)."""


@dataclass(frozen=True, slots=True)
class McapShape:
    """What the header, footer and summary of one mcap file say."""

    profile: str | None
    """The header record's profile (``None``: no header record to read)."""
    scan: str | None
    """Why rosbags would misread the file through its summary, so its data section is read
    instead (``None``: rosbags reads it, or the file is not complete: salvage decides)."""
    summary_crc_fails: bool = False
    """The summary section's stored CRC (nonzero) does not match it."""


def _profile(head: bytes) -> str | None:
    if head[:8] != _MAGIC or head[8:9] != b"\x01":
        return None
    try:
        return read_bytes(head, 17)[0].decode(errors="replace")
    except struct.error:
        return None


@dataclass(slots=True)
class _Summary:
    schemas: dict[int, tuple[str, str]]
    channels: dict[int, int]
    indexes: list[dict[int, int]]
    counted: set[int]
    message_count: int


def _summary(raw: bytes) -> _Summary:
    """The summary's records as rosbags reads them: up to the first summary offset record."""
    found = _Summary({}, {}, [], set(), 0)
    pos = 0
    while pos + 9 <= len(raw):
        op = raw[pos]
        (length,) = _U64.unpack_from(raw, pos + 1)
        body = raw[pos + 9 : pos + 9 + length]
        if op in (0x02, 0x0E) or len(body) != length:
            break
        if op == 0x03:
            (key,) = _U16.unpack_from(body, 0)
            name, at = read_bytes(body, 2)
            encoding, _ = read_bytes(body, at)
            found.schemas[key] = (name.decode(errors="replace"), encoding.decode(errors="replace"))
        elif op == 0x04:
            key, schema = struct.unpack_from("<HH", body, 0)
            found.channels[key] = schema
        elif op == 0x08:
            entries, _ = read_bytes(body, 32)
            offsets = dict(struct.iter_unpack("<HQ", entries[: len(entries) // 10 * 10]))
            found.indexes.append(offsets)
            found.counted.update(offsets)
        elif op == 0x0B:
            found.message_count = _U64.unpack_from(body, 0)[0]
            entries, _ = read_bytes(body, 42)
            found.counted.update(
                k for k, v in struct.iter_unpack("<HQ", entries[: len(entries) // 10 * 10]) if v
            )
        pos += 9 + length
    return found


def _scan_reason(summary: _Summary) -> str | None:
    foreign = sorted(
        (k, name, enc)
        for k, (name, enc) in summary.schemas.items()
        if enc not in ROSBAGS_SCHEMA_ENCODINGS
    )
    if foreign:
        key, name, encoding = foreign[0]
        return f"schema {key} ({name}) is encoded as {encoding!r}, which rosbags does not read"
    if not summary.indexes:
        return "its summary lists no chunk index (an unindexed file)"
    if any(not offsets for offsets in summary.indexes):
        return "its chunk indexes give no message index (written with noMessageIndex)"
    unrepeated = sorted(k for k in summary.counted if k not in summary.channels)
    if unrepeated or (summary.message_count and not summary.channels):
        return "its summary does not repeat every channel (written with noRepeatedChannels)"
    if any(s and s not in summary.schemas for s in summary.channels.values()):
        return "its summary does not repeat every schema (written with noRepeatedSchemas)"
    return None


def mcap_shape(path: Path) -> McapShape:
    """The profile of the mcap file ``path``, and why rosbags cannot read it through its
    summary (:class:`McapShape`).

    Raises:
        OSError: the file cannot be read.
    """
    with path.open("rb") as file:
        size = file.seek(0, 2)
        file.seek(0)
        profile = _profile(file.read(4096))
        if size < 8 + _FOOTER:
            return McapShape(profile, None)
        file.seek(size - _FOOTER)
        footer = file.read(_FOOTER)
        if footer[:9] != b"\x02" + _U64.pack(20) or footer[-8:] != _MAGIC:
            return McapShape(profile, None)  # cut short, or not mcap: salvage or rosbags say
        summary_start, _, stored = struct.unpack_from("<QQI", footer, 9)
        if not summary_start:
            return McapShape(profile, "it has no summary section (an unindexed file)")
        if not 8 <= summary_start <= size - _FOOTER:
            return McapShape(profile, None)  # rosbags refuses it: BAG-1
        file.seek(summary_start)
        raw = file.read(size - _FOOTER - summary_start)
    fails = bool(stored) and zlib.crc32(footer[:25], zlib.crc32(raw)) != stored
    try:
        reason = _scan_reason(_summary(raw))
    except (struct.error, IndexError):
        reason = None  # a summary that does not parse: rosbags' error, or mcapcheck's
    return McapShape(profile, reason, fails)
