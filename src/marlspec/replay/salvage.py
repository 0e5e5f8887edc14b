"""Reading what is intact of a damaged mcap bag, and checking mcap's CRCs.

rosbags opens an mcap file from its footer and summary, so a file cut short (a recorder killed,
a copy interrupted) does not open at all. :func:`salvage_mcap` scans such a file from its start
instead, record by record, and keeps every chunk (and every message outside a chunk) that is
complete and whose CRC, when the writer stored one, matches; it stops at the record the cut
falls in. The result reads like a rosbags reader (:class:`SalvagedReader`) and says what was lost
(:class:`Damage`): the replay goes on with a BAG-8 warning.

Damage that is not a cut is corruption, not loss: a chunk whose CRC does not match, a record
that does not parse although it is complete, or a data section whose CRC (the ``DataEnd``
record) does not match. A replay that skipped such a chunk would join the steps on either side
of it into transitions that never happened, so it is a BAG-1 finding (:class:`CorruptMcap`).
rosbags checks a chunk's CRC itself when it reads the chunk, but not the data section's;
:func:`~marlspec.replay.mcapcheck.mcap_error` does, for a complete file, with its summary's and
the summary against the data. rosbags' own writer stores no CRC (zero: "not computed"), so only
bags written by rosbag2 (the C++ ``mcap`` library) or other tools carry them.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

__all__ = [
    "CorruptMcap",
    "Damage",
    "SalvagedReader",
    "listed_files",
    "mcap_files",
    "salvage_mcap",
]

_MAGIC = b"\x89MCAP0\r\n"
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK = struct.Struct("<QQQI")  # start, end, uncompressed size, CRC


class CorruptMcap(Exception):
    """A complete record of the file is wrong (a CRC mismatch, a record that does not parse)."""


@dataclass(frozen=True, slots=True)
class Damage:
    """Where an mcap file is cut and what the cut record held, as far as it can be read."""

    file: Path
    size: int
    """The file's size in bytes."""
    offset: int
    """Where the record the cut falls in starts (the intact data ends here)."""
    record: str
    """What that record is (``"a chunk"``, ``"a record header"``, ...)."""
    missing: int | None
    """How many bytes of that record are missing (``None``: its length is cut too)."""
    start_ns: int | None = None
    """The first log time of the cut chunk, when its header survived."""
    end_ns: int | None = None
    """The last log time of the cut chunk, when its header survived."""

    def describe(self) -> str:
        text = f"{self.file.name} ends at byte {self.size}"
        text += f", inside {self.record} at byte {self.offset}"
        if self.missing is not None:
            text += f" ({self.missing} of its bytes missing"
            if self.start_ns is not None and self.end_ns is not None:
                text += f"; log times {self.start_ns} to {self.end_ns} ns"
            text += ")"
        return text


@dataclass(slots=True)
class _FileScan:
    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, bytes]] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    chunks: int = 0
    damage: Damage | None = None


def _string(view: bytes | memoryview, pos: int) -> tuple[str, int]:
    (size,) = _U32.unpack_from(view, pos)
    end = pos + 4 + size
    if end > len(view):
        raise CorruptMcap("a string runs past its record")
    return bytes(view[pos + 4 : end]).decode(), end


def _records(view: memoryview, scan: _FileScan, messages: list[tuple[int, int, bytes]]) -> None:
    """Parse the schema, channel and message records of a complete chunk body (or of one
    record outside a chunk) into ``scan`` and ``messages``."""
    pos = 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise CorruptMcap("a record header runs past its chunk")
        op = view[pos]
        (length,) = _U64.unpack_from(view, pos + 1)
        body = view[pos + 9 : pos + 9 + length]
        if len(body) != length:
            raise CorruptMcap("a record runs past its chunk")
        _record(op, body, scan, messages)
        pos += 9 + length


def _record(op: int, body: memoryview, scan: _FileScan, out: list[tuple[int, int, bytes]]) -> None:
    try:
        if op == 0x03:
            (key,) = _U16.unpack_from(body, 0)
            name, pos = _string(body, 2)
            encoding, pos = _string(body, pos)
            (size,) = _U32.unpack_from(body, pos)
            scan.schemas[key] = (name, encoding, bytes(body[pos + 4 : pos + 4 + size]).decode())
        elif op == 0x04:
            key, schema = struct.unpack_from("<HH", body, 0)
            topic, pos = _string(body, 4)
            encoding, pos = _string(body, pos)
            (size,) = _U32.unpack_from(body, pos)
            scan.channels[key] = (schema, topic, encoding, bytes(body[pos + 4 : pos + 4 + size]))
        elif op == 0x05:
            channel, _, log_time, _ = struct.unpack_from("<HIQQ", body, 0)
            if channel not in scan.channels:
                raise CorruptMcap(f"a message names channel {channel}, which no record defines")
            out.append((channel, log_time, bytes(body[22:])))
    except (struct.error, UnicodeDecodeError) as err:
        raise CorruptMcap(f"a record (opcode 0x{op:02x}) does not parse: {err}") from err


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    """A chunk's records, decompressed to the ``size`` its header gives, and never past it.

    rosbags decompresses a whole chunk whatever its header says, so a 32 kB zstd chunk took 2 GB
    before its size was compared; here the output stops one byte past ``size``, and a ``size``
    of more than half the memory free here is refused before anything is decompressed.

    Raises:
        CorruptMcap: an unknown compression, data that does not decompress, or decompresses to
            another size than the header's, or a header size beyond the free memory.
    """
    if compression == "":
        return data
    if compression not in _DECOMPRESSORS:
        raise CorruptMcap(f"unsupported chunk compression {compression!r}")
    room = _free_memory()
    if room is not None and size > room // 2:
        raise CorruptMcap(
            f"a chunk of {len(data)} compressed bytes says it decompresses to {size} bytes, "
            f"more than half the memory free here ({room} bytes): not decompressed (a "
            "decompression bomb, or a bag for a machine with more memory)"
        )
    out = bytearray()
    rest = data
    try:
        while rest and len(out) <= size:  # frame by frame, as many as the chunk holds
            decompressor = _DECOMPRESSORS[compression]()
            out += decompressor.decompress(rest, max_length=size + 1 - len(out))
            if not decompressor.eof:
                break  # cut short, or past the size: the length test below says which
            rest = decompressor.unused_data
    except Exception as err:  # the decompressor's own error for damaged data
        raise CorruptMcap(f"a chunk does not decompress: {err}") from err
    if len(out) != size:
        more = "more than" if len(out) > size else f"{len(out)} bytes, not"
        raise CorruptMcap(f"a chunk decompresses to {more} the {size} bytes its header says")
    return bytes(out)


def _zstd() -> Any:
    try:  # what rosbags decompresses zstd chunks with: the standard library's from 3.14
        from compression import zstd  # type: ignore[import-not-found,unused-ignore]
    except ImportError:
        from backports import zstd  # type: ignore[no-redef,unused-ignore]
    return zstd.ZstdDecompressor()


def _lz4() -> Any:
    import lz4.frame  # type: ignore[import-untyped,unused-ignore]  # what rosbags uses

    return lz4.frame.LZ4FrameDecompressor()


_DECOMPRESSORS: dict[str, Callable[[], Any]] = {"zstd": _zstd, "lz4": _lz4}
"""A fresh streaming decompressor (``decompress(data, max_length)``, ``eof``,
``unused_data``) for each chunk compression mcap names."""


def _free_memory() -> int | None:
    """The memory the kernel says is available (``MemAvailable``), in bytes; ``None`` where
    it does not say."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


@dataclass(frozen=True, slots=True)
class _ChunkContent:
    """A chunk record's header, and the records it holds, decompressed and CRC checked."""

    start: int
    end: int
    """The log times the header gives."""
    compression: str
    compressed: int
    """The size of the records as the chunk stores them (compressed or not)."""
    raw: bytes
    """The records, as many bytes as the header's uncompressed size."""


def _open_chunk(body: bytes | memoryview, offset: int) -> _ChunkContent:
    """The chunk record ``body`` (found at byte ``offset`` of its file) opened: its header read,
    its records decompressed to the size it gives and checked against the CRC it stores.

    Raises:
        CorruptMcap: the records are cut short, do not decompress, are not the size the header
            gives, or fail its CRC.
        struct.error: the header runs past the record.
        UnicodeDecodeError: the header's compression is no UTF-8.
    """
    start, end, size, crc = _CHUNK.unpack_from(body, 0)
    compression, pos = _string(body, 28)
    (compressed,) = _U64.unpack_from(body, pos)
    data = bytes(body[pos + 8 : pos + 8 + compressed])
    if len(data) != compressed:
        raise CorruptMcap(f"the chunk at byte {offset} holds fewer bytes than it says")
    if not compression and len(data) != size:  # _decompress checks a compressed chunk's size
        raise CorruptMcap(
            f"the chunk at byte {offset} holds {len(data)} bytes of records, not the {size} bytes "
            "its header says"
        )
    raw = _decompress(data, compression, size)
    if crc and zlib.crc32(raw) != crc:
        raise CorruptMcap(
            f"the chunk at byte {offset} (log times {start} to {end} ns) fails its CRC check "
            "(checksum mismatch): its messages were altered"
        )
    return _ChunkContent(start, end, compression, compressed, raw)


def _chunk(view: memoryview, offset: int, scan: _FileScan) -> None:
    raw = _open_chunk(view, offset).raw
    messages: list[tuple[int, int, bytes]] = []
    _records(memoryview(raw), scan, messages)
    scan.messages += messages
    scan.chunks += 1


def _scan(path: Path) -> _FileScan:
    data = path.read_bytes()
    view = memoryview(data)
    size = len(data)
    if data[:8] != _MAGIC:
        raise CorruptMcap(f"{path.name} does not start with the mcap magic")
    scan = _FileScan()
    pos = 8
    while True:
        if pos + 9 > size:
            scan.damage = Damage(path, size, pos, "a record header", None)
            return scan
        op = data[pos]
        (length,) = _U64.unpack_from(view, pos + 1)
        body = view[pos + 9 : pos + 9 + length]
        if len(body) != length:
            what = {0x06: "a chunk", 0x05: "a message"}.get(op, f"a record (opcode 0x{op:02x})")
            first = last = None
            if op == 0x06 and len(body) >= 16:
                first, last = struct.unpack_from("<QQ", body, 0)
            scan.damage = Damage(path, size, pos, what, 9 + length - (size - pos), first, last)
            return scan
        if op == 0x0F:
            (crc,) = _U32.unpack_from(body, 0)
            if crc and zlib.crc32(view[:pos]) != crc:
                raise CorruptMcap(f"{path.name}: the data section fails its CRC check")
            return scan
        if op == 0x02:  # a footer without a DataEnd record: the data ended here
            return scan
        if op == 0x06:
            _chunk(body, pos, scan)
        elif op in (0x03, 0x04, 0x05):
            _record(op, body, scan, scan.messages)
        pos += 9 + length


def mcap_files(path: Path) -> list[Path]:
    """The mcap storage files of the bag at ``path`` (a file, or a directory), in file order."""
    if path.is_file():
        return [path] if path.suffix.lower() == ".mcap" else []
    names = listed_files(path)
    files = [path / n for n in names if (path / n).is_file()] or sorted(path.glob("*.mcap"))
    return [f for f in files if f.suffix.lower() == ".mcap"]


def listed_files(path: Path) -> list[str]:
    """The names of the storage files the ``metadata.yaml`` of the directory ``path`` lists, in
    its order, as rosbags reads them (the last part of each path); ``[]`` when it lists none or
    cannot be read."""
    meta = path / "metadata.yaml"
    if not path.is_dir() or not meta.is_file():
        return []
    listed = _metadata(meta).get("relative_file_paths", [])
    if not isinstance(listed, list):
        return []
    return [PurePath(str(p)).name for p in listed]


def _metadata(meta: Path) -> dict[str, Any]:
    try:
        from ruamel.yaml import YAML

        loaded = YAML(typ="safe").load(meta.read_text(encoding="utf-8"))
        info = loaded["rosbag2_bagfile_information"]
    except Exception:  # an unreadable metadata.yaml: salvage goes by the files alone
        return {}
    return info if isinstance(info, dict) else {}


def _metadata_counts(path: Path) -> tuple[dict[str, int], int | None]:
    """The message count metadata.yaml gives each topic, and the last log time it gives."""
    meta = path / "metadata.yaml"
    if not path.is_dir() or not meta.is_file():
        return {}, None
    counts: dict[str, int] = {}
    info = _metadata(meta)
    try:
        end: int | None = int(info["starting_time"]["nanoseconds_since_epoch"]) + int(
            info["duration"]["nanoseconds"]
        )
    except (KeyError, TypeError, ValueError):
        end = None
    for entry in info.get("topics_with_message_count", []) or []:
        try:
            name = str(entry["topic_metadata"]["name"])
            counts[name] = counts.get(name, 0) + int(entry["message_count"])
        except (KeyError, TypeError, ValueError):
            continue
    return counts, end


class SalvagedReader:
    """The intact part of a damaged mcap bag, read like a rosbags ``Reader`` (``connections``,
    ``messages``, ``close``), and an account of what was lost (:meth:`loss`)."""

    def __init__(self, path: Path, files: list[Path]) -> None:
        from rosbags.interfaces import (
            Connection,
            ConnectionExtRosbag2,
            MessageDefinition,
            MessageDefinitionFormat,
        )

        formats = {
            "ros2msg": MessageDefinitionFormat.MSG,
            "ros2idl": MessageDefinitionFormat.IDL,
            "omgidl": MessageDefinitionFormat.IDL,
        }
        self.path = path
        self.is_open = True
        self.damage: list[Damage] = []
        self.chunks = 0
        keys: dict[tuple[str, str, str], int] = {}
        meta: dict[int, tuple[str, str, str, str, str, bytes]] = {}
        counts: dict[int, int] = {}
        self._messages: list[tuple[int, int, bytes]] = []
        cutoff = 2**64
        for file in files:
            scan = _scan(file)
            self.chunks += scan.chunks
            if scan.damage is not None:
                self.damage.append(scan.damage)
            ids: dict[int, int] = {}
            for channel, (schema_id, topic, encoding, metadata) in scan.channels.items():
                name, fmt, text = scan.schemas.get(schema_id, ("", "", ""))
                key = (topic, name, encoding)
                number = keys.setdefault(key, len(keys) + 1)
                meta.setdefault(number, (topic, name, fmt, text, encoding, metadata))
                ids[channel] = number
            if scan.damage is not None:
                cutoff = min(cutoff, _cutoff(scan))
            for channel, log_time, data in scan.messages:
                self._messages.append((ids[channel], log_time, data))
        # keep a prefix in time: nothing logged at or after the earliest cut, so messages of
        # later files (a split bag cut in one of its files) do not bridge the lost ones
        self.cutoff = cutoff
        self.dropped = sum(1 for m in self._messages if m[1] >= cutoff)
        self._messages = sorted((m for m in self._messages if m[1] < cutoff), key=lambda m: m[1])
        for number, _, _ in self._messages:
            counts[number] = counts.get(number, 0) + 1
        self.connections: list[Any] = []
        for number, (topic, name, fmt, text, encoding, metadata) in meta.items():
            msgdef = MessageDefinition(formats.get(fmt, MessageDefinitionFormat.NONE), text)
            self.connections.append(
                Connection(
                    number,
                    topic,
                    name,
                    msgdef,
                    "",
                    counts.get(number, 0),
                    ConnectionExtRosbag2(encoding, _qos(metadata)),
                    self,
                )
            )
        self._by_id = {c.id: c for c in self.connections}
        self._expected, self._end = _metadata_counts(path)

    def messages(self, connections: Collection[Any] = ()) -> Iterator[tuple[Any, int, bytes]]:
        wanted = {c.id for c in connections} or set(self._by_id)
        for number, log_time, data in self._messages:
            if number in wanted:
                yield self._by_id[number], log_time, data

    def close(self) -> None:
        self.is_open = False

    def loss(self, topics: Collection[str]) -> str:
        """What the damage cost the replay of ``topics``: where each file is cut, what was read,
        and (when metadata.yaml says how many there were) how many messages were lost."""
        read: dict[str, int] = {}
        last = None
        for c in self.connections:
            if c.topic in topics:
                read[c.topic] = read.get(c.topic, 0) + c.msgcount
        for number, log_time, _ in self._messages:
            if self._by_id[number].topic in topics:
                last = log_time
        parts = [d.describe() for d in self.damage] or ["the file's index is unreadable"]
        text = "; ".join(parts) + (
            f": replayed the {self.chunks} intact chunk(s), {sum(read.values())} message(s) of "
            "the mapped topics"
        )
        if last is not None:
            text += f" up to log time {last} ns"
        if self.dropped:
            text += (
                f" (and left out {self.dropped} message(s) of the bag logged at or after the "
                f"cut, {self.cutoff} ns, so that the replay is a prefix of the recording)"
            )
        lost = {
            t: self._expected[t] - read.get(t, 0)
            for t in sorted(topics)
            if t in self._expected and self._expected[t] > read.get(t, 0)
        }
        if lost:
            text += f"; lost {sum(lost.values())} message(s) that metadata.yaml lists (" + (
                ", ".join(f"{t}: {n}" for t, n in lost.items()) + ")"
            )
            if self._end is not None:
                text += f", the bag's log times went on to {self._end} ns"
        elif not self._expected:
            text += "; how many messages followed the cut is unknown (no metadata.yaml)"
        return text


def _cutoff(scan: _FileScan) -> int:
    """The log time from which a cut file may have lost messages: the first of its cut chunk
    when that chunk's header survived, else just after its last intact message."""
    damage = scan.damage
    if damage is not None and damage.start_ns is not None:
        return damage.start_ns
    return max((m[1] for m in scan.messages), default=-1) + 1


def _qos(metadata: bytes) -> list[Any]:
    try:
        from rosbags.rosbag2.storage_mcap import get_qos

        return list(get_qos(metadata))
    except Exception:  # QoS that does not parse does not matter to a replay
        return []


def salvage_mcap(path: Path) -> SalvagedReader | None:
    """The intact part of the mcap bag at ``path`` (``None``: it is not an mcap bag).

    Raises:
        CorruptMcap: a complete record of it is wrong (a BAG-1 finding, not a loss).
    """
    files = mcap_files(path)
    if not files:
        return None
    return SalvagedReader(path, files)
