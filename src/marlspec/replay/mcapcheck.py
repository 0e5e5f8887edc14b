"""Checking a complete mcap file against itself: its CRCs, and its summary against its data.

rosbags opens an mcap file from its end. It takes the schemas and channels that the summary
section repeats, reads the chunks that the summary's chunk indexes list, and keeps a chunk's
messages only when their log times lie in the index's range and the index counts messages on
their channel. Nothing in rosbags compares the summary with the data section, so a summary that
lies replays what it says: a chunk index listed twice replays a chunk twice, one dropped (the
statistics adjusted to match) or an end time moved back loses messages without a count that
disagrees, a channel redefined in the summary decodes every message as another type.

:func:`mcap_error` reads the file once, front to back in blocks (a bag can be GBs), and says
why it is not what its summary claims:

- the data section's CRC (the ``DataEnd`` record) and the summary's (the footer), each when
  nonzero, computed as rosbag2's writer (the C++ ``mcap`` library) computes them: the data
  section from the file's first byte to the ``DataEnd`` record, the summary from its first byte
  through the footer's ``summary_offset_start`` field;
- each chunk record of the data section listed by exactly one chunk index of the summary (when
  the summary lists any: without chunk indexes rosbags reads the data section itself), with the
  record's offset, length, log times, compression and sizes, and message index offsets that
  count the chunk's messages on each channel as the chunk holds them; each message of a chunk
  logged within the chunk's own log times; no message outside the chunks rosbags reads;
- the schema and channel records of the summary the same as those of the data section (inside
  chunks, where rosbag2 writes them), each channel that has messages defined by the summary,
  and the statistics' message counts those of the data section;
- the summary starting where the data section's ``DataEnd`` record ends (a footer pointing
  elsewhere has rosbags read data records as the summary, or summary records as data).

Nothing is compared for a file without a summary (rosbags then reads the data section itself).
"""

from __future__ import annotations

import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from .mcapchunk import CorruptMcap, open_chunk, read_bytes

__all__ = ["mcap_error"]

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = 9 + 20 + 8  # the footer record, then the closing magic
_DATA_END = 9 + 4
_BLOCK = 1 << 22
_SHOWN = 3  # disagreements named in one finding
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MESSAGE = struct.Struct("<BQHIQ")  # opcode, length, channel, sequence, log time
_CHUNK_INDEX = struct.Struct("<QQQQ")  # start, end, chunk offset, chunk length
_STATISTICS = struct.Struct("<QHIIIIQQ")
_ENTRY = struct.Struct("<HQ")


@dataclass(frozen=True, slots=True)
class _ChunkRecord:
    """A chunk as the data section holds it, or as a chunk index describes it."""

    offset: int
    length: int
    """The whole record, its opcode and length included."""
    start: int
    end: int
    compression: str
    compressed: int
    uncompressed: int
    counts: dict[int, int]
    """Messages per channel: those the chunk holds, or those the index's message index
    offsets count (as rosbags counts them)."""


@dataclass(slots=True)
class _Records:
    """The schemas, channels and chunks of one section of the file, in the order found."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, bytes]] = field(default_factory=dict)
    summary_schemas: list[tuple[int, tuple[str, str, bytes]]] = field(default_factory=list)
    summary_channels: list[tuple[int, tuple[int, str, str, bytes]]] = field(default_factory=list)
    chunks: list[_ChunkRecord] = field(default_factory=list)
    loose: Counter[int] = field(default_factory=Counter)
    """Messages outside any chunk, per channel."""
    statistics: tuple[int, dict[int, int]] | None = None
    problems: list[str] = field(default_factory=list)


class _Stream:
    """The file read front to back, with the CRC of what was read since :meth:`restart` (when
    ``checksum`` is on)."""

    def __init__(self, file: BinaryIO) -> None:
        self._file = file
        self.pos = 0
        self.crc = 0
        self.checksum = False

    def restart(self, checksum: bool) -> None:
        self.crc = 0
        self.checksum = checksum

    def read(self, size: int) -> bytes:
        data = self._file.read(size)
        if len(data) != size:
            raise CorruptMcap(f"the file ends at byte {self.pos + len(data)}, inside a record")
        if self.checksum:
            self.crc = zlib.crc32(data, self.crc)
        self.pos += size
        return data

    def skip(self, size: int) -> None:
        if not self.checksum:
            self.pos = self._file.seek(self.pos + size)
            return
        while size:
            size -= len(self.read(min(size, _BLOCK)))


def _text(body: bytes, pos: int) -> tuple[str, int]:
    data, end = read_bytes(body, pos)
    return data.decode(), end


def _parse_schema(body: bytes) -> tuple[int, tuple[str, str, bytes]]:
    (key,) = _U16.unpack_from(body, 0)
    name, pos = _text(body, 2)
    encoding, pos = _text(body, pos)
    data, _ = read_bytes(body, pos)
    return key, (name, encoding, data)


def _parse_channel(body: bytes) -> tuple[int, tuple[int, str, str, bytes]]:
    key, schema = struct.unpack_from("<HH", body, 0)
    topic, pos = _text(body, 4)
    encoding, pos = _text(body, pos)
    metadata, _ = read_bytes(body, pos)
    return key, (schema, topic, encoding, metadata)


def _channel_text(channel: tuple[int, str, str, bytes]) -> str:
    return f"{channel[1]} (schema {channel[0]}, {channel[2] or 'no'} encoding)"


def _schema_text(schema: tuple[str, str, bytes]) -> str:
    first = schema[2].decode(errors="replace").strip().split("\n", 1)[0][:40]
    return f"{schema[0]} ({schema[1] or 'no'} encoding, {len(schema[2])} bytes: {first!r}...)"


def _define(op: int, body: bytes, records: _Records) -> None:
    """A schema or channel record of the data section (in a chunk or not)."""
    if op == 0x03:
        key, schema = _parse_schema(body)
        known_schema = records.schemas.setdefault(key, schema)
        if known_schema != schema:
            records.problems.append(
                f"the data section defines schema {key} twice, differently "
                f"({_schema_text(known_schema)}; {_schema_text(schema)})"
            )
    else:
        key, channel = _parse_channel(body)
        known = records.channels.setdefault(key, channel)
        if known != channel:
            records.problems.append(
                f"the data section defines channel {key} twice, differently "
                f"({_channel_text(known)}; {_channel_text(channel)})"
            )


def _chunk(body: bytes, offset: int, records: _Records) -> None:
    """A chunk record of the data section: its header, and every record it holds."""
    chunk = open_chunk(body, offset)
    raw, size, start, end = chunk.raw, len(chunk.raw), chunk.start, chunk.end
    channels: list[int] = []
    times: list[int] = []
    pos, unpack = 0, _MESSAGE.unpack_from
    while pos < size:
        if pos + 9 > size:
            raise CorruptMcap(f"a record header runs past the end of the chunk at byte {offset}")
        op = raw[pos]
        if op == 0x05 and pos + 23 <= size:
            _, length, channel, _, log_time = unpack(raw, pos)
            if length < 22:
                raise CorruptMcap(f"a message of the chunk at byte {offset} is too short")
            channels.append(channel)
            times.append(log_time)
        else:
            (length,) = _U64.unpack_from(raw, pos + 1)
            if op in (0x03, 0x04) and pos + 9 + length <= size:
                _define(op, raw[pos + 9 : pos + 9 + length], records)
        pos += 9 + length
    if pos != size:
        raise CorruptMcap(f"a record runs past the end of the chunk at byte {offset}")
    if times and (min(times) < start or max(times) > end):
        records.problems.append(
            f"the chunk at byte {offset} holds messages logged from {min(times)} to "
            f"{max(times)} ns, outside its own log times ({start} to {end} ns): rosbags skips "
            "those outside"
        )
    records.chunks.append(
        _ChunkRecord(
            offset,
            9 + len(body),
            start,
            end,
            chunk.compression,
            chunk.compressed,
            size,
            Counter(channels),
        )
    )


def _data_section(stream: _Stream, bound: int, records: _Records) -> tuple[int, int] | None:
    """Read the data section (from the header record, up to ``bound``) into ``records``:
    ``(where its DataEnd record ends, the CRC of the bytes before it)``, ``None`` without one."""
    while stream.pos < bound:
        at, crc = stream.pos, stream.crc
        if at + 9 > bound:
            raise CorruptMcap(f"a record header at byte {at} runs past the data section")
        head = stream.read(9)
        op = head[0]
        (length,) = _U64.unpack_from(head, 1)
        if at + 9 + length > bound:
            raise CorruptMcap(
                f"the record at byte {at} (opcode 0x{op:02x}, {length} bytes) runs past the data "
                f"section, which ends at byte {bound}"
            )
        if op == 0x0F:
            stream.skip(length)
            return stream.pos, crc
        if op == 0x06:
            _chunk(stream.read(length), at, records)
        elif op in (0x03, 0x04):
            _define(op, stream.read(length), records)
        elif op == 0x05 and length >= 22:
            (channel,) = _U16.unpack_from(stream.read(2), 0)
            records.loose[channel] += 1
            stream.skip(length - 2)
        else:
            stream.skip(length)
    return None


def _chunk_index(body: bytes) -> _ChunkRecord:
    start, end, offset, length = _CHUNK_INDEX.unpack_from(body, 0)
    entries, pos = read_bytes(body, 32)
    offsets = dict(_ENTRY.iter_unpack(entries[: len(entries) // 10 * 10]))
    (index_length,) = _U64.unpack_from(body, pos)
    name, pos = _text(body, pos + 8)
    compressed, uncompressed = struct.unpack_from("<QQ", body, pos)
    # the messages per channel as rosbags counts them: from the gaps between the offsets of the
    # message index records that follow the chunk (15 bytes of record header, 16 a message)
    ordered = sorted((v, k) for k, v in offsets.items())
    ends = [v for v, _ in ordered[1:]] + [offset + length + index_length] * bool(ordered)
    counts = {k: gap // 16 for (v, k), e in zip(ordered, ends, strict=True) if (gap := e - v - 15)}
    return _ChunkRecord(offset, length, start, end, name, compressed, uncompressed, counts)


def _statistics(body: bytes) -> tuple[int, dict[int, int]]:
    count = _STATISTICS.unpack_from(body, 0)[0]
    entries, _ = read_bytes(body, _STATISTICS.size)
    return count, dict(_ENTRY.iter_unpack(entries[: len(entries) // 10 * 10]))


def _summary_section(stream: _Stream, footer: int, records: _Records) -> None:
    """Read the summary section (up to the footer at ``footer``) as rosbags does: its records
    up to the first summary offset record."""
    reading = True
    while stream.pos < footer:
        at = stream.pos
        if at + 9 > footer:
            raise CorruptMcap(f"a summary record header at byte {at} runs into the footer")
        head = stream.read(9)
        op = head[0]
        (length,) = _U64.unpack_from(head, 1)
        if at + 9 + length > footer:
            raise CorruptMcap(f"the summary record at byte {at} runs into the footer")
        reading = reading and op not in (0x02, 0x0E)
        if not reading or op not in (0x03, 0x04, 0x08, 0x0B):
            stream.skip(length)
            continue
        body = stream.read(length)
        if op == 0x03:
            records.summary_schemas.append(_parse_schema(body))
        elif op == 0x04:
            records.summary_channels.append(_parse_channel(body))
        elif op == 0x08:
            records.chunks.append(_chunk_index(body))
        else:
            records.statistics = _statistics(body)


def _counts_text(counts: dict[int, int]) -> str:
    return ", ".join(f"channel {k}: {v}" for k, v in sorted(counts.items())) or "none"


def _index_problems(data: _Records, summary: _Records) -> list[str]:
    """How the summary's chunk indexes disagree with the chunks of the data section."""
    if not summary.chunks:
        return []  # rosbags reads the data section itself
    problems = []
    chunks = {c.offset: c for c in data.chunks}
    seen: set[int] = set()
    for number, index in enumerate(summary.chunks, 1):
        chunk = chunks.get(index.offset)
        where = f"the summary's chunk index #{number} (byte {index.offset})"
        if chunk is None:
            problems.append(f"{where} points where the data section has no chunk")
            continue
        if index.offset in seen:
            problems.append(
                f"the summary lists the chunk at byte {index.offset} more than once (again as "
                f"chunk index #{number}): its messages would replay once per listing"
            )
            continue
        seen.add(index.offset)
        ours = (index.length, index.compression, index.compressed, index.uncompressed)
        theirs = (chunk.length, chunk.compression, chunk.compressed, chunk.uncompressed)
        if ours != theirs:
            problems.append(
                f"{where} gives the chunk's length, compression, compressed and uncompressed "
                f"size as {ours}, the chunk record as {theirs}"
            )
        holds = {k: v for k, v in chunk.counts.items() if v}
        if holds and (index.start, index.end) != (chunk.start, chunk.end):
            problems.append(
                f"{where} gives log times {index.start} to {index.end} ns, the chunk record "
                f"{chunk.start} to {chunk.end} ns: rosbags skips the messages outside the "
                "index's times"
            )
        if index.counts != holds:
            problems.append(
                f"{where} counts messages per channel as {_counts_text(index.counts)} (its message "
                f"index offsets), the chunk holds {_counts_text(holds)}: rosbags skips a chunk "
                "for a channel it counts none on"
            )
    for chunk in data.chunks:
        total = sum(chunk.counts.values())
        if chunk.offset not in seen and total:
            problems.append(
                f"the chunk at byte {chunk.offset} (log times {chunk.start} to {chunk.end} ns, "
                f"{total} message(s)) is in no chunk index of the summary: rosbags never reads it"
            )
    loose = sum(data.loose.values())
    if loose:
        problems.append(
            f"{loose} message(s) of the data section lie outside any chunk, and rosbags reads "
            "only the chunks the summary lists"
        )
    return problems


def _definition_problems(data: _Records, summary: _Records, used: Counter[int]) -> list[str]:
    """How the summary's schema and channel records disagree with the data section's."""
    problems = []
    for key, schema in summary.summary_schemas:
        known_schema = data.schemas.get(key)
        if known_schema is not None and known_schema != schema:
            problems.append(
                f"the summary defines schema {key} as {_schema_text(schema)}, the data section "
                f"as {_schema_text(known_schema)}"
            )
    for key, channel in summary.summary_channels:
        known = data.channels.get(key)
        if known is not None and known != channel:
            problems.append(
                f"the summary defines channel {key} as {_channel_text(channel)}, the data "
                f"section as {_channel_text(known)}: rosbags decodes its messages by the summary's"
            )
    defined = {key for key, _ in summary.summary_channels}
    for key in sorted(used):
        if key not in data.channels:
            problems.append(
                f"{used[key]} message(s) of the data section are on channel {key}, which it "
                "does not define"
            )
        elif key not in defined:  # defining none is no exception (rosbags lists no topic)
            problems.append(
                f"{used[key]} message(s) of the data section are on channel {key} "
                f"({data.channels[key][1]}), which the summary does not define: rosbags skips them"
            )
    if summary.statistics is not None:
        count, per_channel = summary.statistics
        listed = {k: v for k, v in per_channel.items() if v}
        if (count, listed) != (sum(used.values()), dict(used)):
            problems.append(
                f"the summary's statistics count {count} message(s) ({_counts_text(listed)}), "
                f"the data section holds {sum(used.values())} ({_counts_text(dict(used))})"
            )
    return problems


def _stored_data_crc(file: BinaryIO, end: int) -> int:
    """The CRC of the DataEnd record that ends at ``end`` (0 when there is none there)."""
    if end < 8 + _DATA_END:
        return 0
    file.seek(end - _DATA_END)
    record = file.read(_DATA_END)
    if record[:1] != b"\x0f" or _U64.unpack_from(record, 1)[0] != 4:
        return 0
    (crc,) = _U32.unpack_from(record, 9)
    return int(crc)


def _check(file: BinaryIO, size: int) -> list[str]:
    """Everything that is wrong with the complete mcap file open as ``file``."""
    footer_at = size - _FOOTER
    file.seek(footer_at)
    footer = file.read(_FOOTER)
    if footer[:9] != b"\x02" + _U64.pack(20) or footer[-8:] != _MAGIC:
        return []  # not a footer rosbags accepts: it refused the file already
    summary_start, _, summary_crc = struct.unpack_from("<QQI", footer, 9)
    if summary_start and not 8 <= summary_start <= footer_at:
        return []  # rosbags refuses it too
    data_crc = _stored_data_crc(file, summary_start or footer_at)
    file.seek(0)
    stream = _Stream(file)
    stream.restart(checksum=bool(data_crc))
    if stream.read(8) != _MAGIC:
        return []
    data = _Records()
    end = _data_section(stream, summary_start or footer_at, data)
    problems = data.problems
    if end is not None and data_crc and end[1] != data_crc:
        problems.insert(0, "the data section fails its CRC check (the file was altered)")
    if not summary_start:
        return problems  # rosbags reads the data section itself
    if end is None or end[0] != summary_start:
        ends = "where no DataEnd record ends the data section"
        if end is not None:
            ends = f"but the data section's DataEnd record ends at byte {end[0]}"
        return [*problems, f"the footer says the summary starts at byte {summary_start}, {ends}"]
    summary = _Records()
    stream.restart(checksum=bool(summary_crc))
    _summary_section(stream, footer_at, summary)
    if summary_crc and zlib.crc32(footer[:25], stream.crc) != summary_crc:
        problems.append(
            "the summary section fails its CRC check (it was altered after it was written; "
            "rosbags finds the messages through it)"
        )
    used = data.loose.copy()
    for chunk in data.chunks:
        used.update(chunk.counts)
    used = Counter({k: v for k, v in used.items() if v})
    return [*problems, *_index_problems(data, summary), *_definition_problems(data, summary, used)]


def mcap_error(path: Path, name: str | None = None) -> str | None:
    """Why the complete mcap file ``path`` (``name`` in the message, its file name by default)
    is not what its summary says, or fails a CRC it stores (``None``: it is).

    Raises:
        OSError: the file cannot be read.
    """
    with path.open("rb") as file:
        size = file.seek(0, 2)
        if size < 8 + _FOOTER:
            return None
        try:
            problems = _check(file, size)
        except CorruptMcap as err:
            problems = [str(err)]
        except (struct.error, UnicodeDecodeError) as err:
            problems = [f"a record does not parse: {err}"]
    if not problems:
        return None
    more = len(problems) - _SHOWN
    text = "; ".join(problems[:_SHOWN]) + (f"; and {more} more" if more > 0 else "")
    return f"{name or path.name}: {text}"
