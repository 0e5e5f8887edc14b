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
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any, BinaryIO

from .mcapchunk import CorruptMcap, open_chunk, read_string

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


_Located = tuple[int, int, int, int, int]
"""A message found by a scan: ``(channel, log time, chunk, start, end)``, its bytes at
``start:end`` of the chunk's records when ``chunk`` (the chunk record's offset in the file) is
not ``-1``, else of the file itself (a message outside any chunk)."""


@dataclass(slots=True)
class _FileScan:
    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, bytes]] = field(default_factory=dict)
    messages: list[_Located] = field(default_factory=list)
    chunks: int = 0
    damage: Damage | None = None


def _records(view: memoryview, scan: _FileScan, messages: list[_Located], chunk: int) -> None:
    """Parse the schema, channel and message records of a complete chunk's records (the chunk
    at byte ``chunk`` of its file) into ``scan`` and ``messages``."""
    pos = 0
    while pos < len(view):
        if pos + 9 > len(view):
            raise CorruptMcap("a record header runs past its chunk")
        op = view[pos]
        (length,) = _U64.unpack_from(view, pos + 1)
        body = view[pos + 9 : pos + 9 + length]
        if len(body) != length:
            raise CorruptMcap("a record runs past its chunk")
        _record(op, body, scan, messages, chunk, pos + 9)
        pos += 9 + length


def _record(
    op: int, body: memoryview, scan: _FileScan, out: list[_Located], chunk: int, at: int
) -> None:
    """Parse one record whose ``body`` starts at byte ``at`` of its chunk's records (or, for
    ``chunk`` -1, of its file): a message is kept as where its bytes are, not as the bytes."""
    try:
        if op == 0x03:
            (key,) = _U16.unpack_from(body, 0)
            name, pos = read_string(body, 2)
            encoding, pos = read_string(body, pos)
            (size,) = _U32.unpack_from(body, pos)
            scan.schemas[key] = (name, encoding, bytes(body[pos + 4 : pos + 4 + size]).decode())
        elif op == 0x04:
            key, schema = struct.unpack_from("<HH", body, 0)
            topic, pos = read_string(body, 4)
            encoding, pos = read_string(body, pos)
            (size,) = _U32.unpack_from(body, pos)
            scan.channels[key] = (schema, topic, encoding, bytes(body[pos + 4 : pos + 4 + size]))
        elif op == 0x05:
            channel, _, log_time, _ = struct.unpack_from("<HIQQ", body, 0)
            if channel not in scan.channels:
                raise CorruptMcap(f"a message names channel {channel}, which no record defines")
            out.append((channel, log_time, chunk, at + 22, at + len(body)))
    except (struct.error, UnicodeDecodeError) as err:
        raise CorruptMcap(f"a record (opcode 0x{op:02x}) does not parse: {err}") from err


def _chunk(view: memoryview, offset: int, scan: _FileScan) -> None:
    raw = open_chunk(view, offset).raw
    messages: list[_Located] = []
    _records(memoryview(raw), scan, messages, offset)
    scan.messages += messages
    scan.chunks += 1


def _scan(path: Path) -> _FileScan:
    """Every complete record of the mcap file at ``path``, read from its start one record at a
    time (never the whole file: a cut bag is often the biggest one a robot wrote), up to the
    record its cut falls in (:attr:`_FileScan.damage`)."""
    size = path.stat().st_size
    scan = _FileScan()
    with path.open("rb") as file:
        head = file.read(8)
        if head != _MAGIC:
            raise CorruptMcap(f"{path.name} does not start with the mcap magic")
        crc = zlib.crc32(head)  # of the data section so far, for the DataEnd record's
        pos = 8
        while True:
            header = file.read(9)
            if len(header) < 9:
                scan.damage = Damage(path, size, pos, "a record header", None)
                return scan
            op = header[0]
            (length,) = _U64.unpack_from(header, 1)
            if pos + 9 + length > size:  # cut inside it: read only what a Damage names
                what = {0x06: "a chunk", 0x05: "a message"}.get(op, f"a record (opcode 0x{op:02x})")
                first = last = None
                if op == 0x06 and size - pos - 9 >= 16:
                    first, last = struct.unpack_from("<QQ", file.read(16))
                scan.damage = Damage(path, size, pos, what, 9 + length - (size - pos), first, last)
                return scan
            body = file.read(length)
            if len(body) != length:  # the file shrank while it was read
                raise CorruptMcap(f"{path.name} changed while it was read")
            if op == 0x0F:
                (stored,) = _U32.unpack_from(body, 0)
                if stored and crc != stored:
                    raise CorruptMcap(f"{path.name}: the data section fails its CRC check")
                return scan
            if op == 0x02:  # a footer without a DataEnd record: the data ended here
                return scan
            if op == 0x06:
                _chunk(memoryview(body), pos, scan)
            elif op in (0x03, 0x04, 0x05):
                _record(op, memoryview(body), scan, scan.messages, -1, pos + 9)
            crc = zlib.crc32(body, zlib.crc32(header, crc))
            pos += 9 + length


def _chunk_at(file: BinaryIO, offset: int, path: Path) -> bytes:
    """The records of the chunk at byte ``offset`` of ``file`` (``path``), opened again.

    Raises:
        CorruptMcap: no chunk lies there any more (the file changed since it was scanned), or
            it no longer opens.
    """
    file.seek(offset)
    header = file.read(9)
    length = _U64.unpack_from(header, 1)[0] if len(header) == 9 else -1
    body = file.read(length) if header[:1] == b"\x06" and length >= 0 else b""
    if header[:1] != b"\x06" or len(body) != length:
        raise CorruptMcap(f"{path.name} changed since it was scanned")
    return open_chunk(body, offset).raw


def _read_located(files: list[Path], picked: list[tuple[int, int, int, int]]) -> list[bytes]:
    """The bytes of each ``(file index, chunk, start, end)`` in ``picked``, in that order: each
    file opened once and each chunk decompressed once, in file order."""
    out: list[bytes] = [b""] * len(picked)
    by_chunk: dict[tuple[int, int], list[int]] = {}
    for index, (file_index, chunk, _, _) in enumerate(picked):
        by_chunk.setdefault((file_index, chunk), []).append(index)
    for file_index, path in enumerate(files):
        chunks = sorted(c for f, c in by_chunk if f == file_index)
        if not chunks:
            continue
        with path.open("rb") as file:
            for chunk in chunks:
                raw = b"" if chunk < 0 else _chunk_at(file, chunk, path)
                for index in by_chunk[(file_index, chunk)]:
                    _, _, start, end = picked[index]
                    if chunk < 0:  # a message outside a chunk: read where it lies
                        file.seek(start)
                        out[index] = file.read(end - start)
                    else:
                        out[index] = raw[start:end]
    return out


class _Chunks:
    """The chunks messages are read from in log time order, the last few kept open; a bag
    whose chunks overlap in time so much that more than ``budget`` chunk openings are needed
    is read the other way (:func:`_read_located`: each chunk once, every message at once)."""

    KEPT = 2
    """Chunks kept open: the one being read, and the one before (two files that meet)."""

    def __init__(self, files: list[Path], budget: int) -> None:
        self._files = files
        self._open: dict[int, BinaryIO] = {}
        self._kept: dict[tuple[int, int], bytes] = {}  # in the order last used
        self._left = budget

    def read(self, file_index: int, chunk: int, start: int, end: int) -> bytes | None:
        """The bytes at ``start:end`` (``None``: the budget is spent)."""
        file = self._open.get(file_index)
        if file is None:
            file = self._open[file_index] = self._files[file_index].open("rb")
        if chunk < 0:
            file.seek(start)
            return file.read(end - start)
        key = (file_index, chunk)
        raw = self._kept.pop(key, None)
        if raw is None:
            if self._left == 0:
                return None
            self._left -= 1
            while len(self._kept) >= self.KEPT:  # before the next is read: a chunk less held
                del self._kept[next(iter(self._kept))]
            raw = _chunk_at(file, chunk, self._files[file_index])
        self._kept[key] = raw
        return raw[start:end]

    def close(self) -> None:
        for file in self._open.values():
            file.close()
        self._open.clear()
        self._kept.clear()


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


def bag_metadata(path: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` of the bag directory ``path`` (empty: none, or it
    cannot be read)."""
    meta = path / "metadata.yaml"
    return _metadata(meta) if path.is_dir() and meta.is_file() else {}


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

    def __init__(self, path: Path, files: list[Path], scanned: str | None = None) -> None:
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
        self.scanned = scanned
        """Why a complete bag was read by this scan rather than rosbags (``None``: a cut
        bag, salvaged)."""
        self.damage: list[Damage] = []
        self.chunks = 0
        keys: dict[tuple[str, str, str], int] = {}
        meta: dict[int, tuple[str, str, str, str, str, bytes]] = {}
        counts: dict[int, int] = {}
        self._files = files
        self._messages: list[tuple[int, int, int, int, int, int]] = []
        """``(connection id, log time, file index, chunk, start, end)``: where each is."""
        cutoff = 2**64
        for file_index, file in enumerate(files):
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
            for channel, log_time, chunk, start, end in scan.messages:
                self._messages.append((ids[channel], log_time, file_index, chunk, start, end))
        # keep a prefix in time: nothing logged at or after the earliest cut, so messages of
        # later files (a split bag cut in one of its files) do not bridge the lost ones
        self.cutoff = cutoff
        self.dropped = sum(1 for m in self._messages if m[1] >= cutoff)
        self._messages = sorted((m for m in self._messages if m[1] < cutoff), key=lambda m: m[1])
        for number, *_ in self._messages:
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

    @property
    def listed(self) -> dict[str, int]:
        """The message count the bag's metadata.yaml gives each topic (empty: none)."""
        return dict(self._expected)

    def messages(self, connections: Collection[Any] = ()) -> Iterator[tuple[Any, int, bytes]]:
        """``(connection, log time, bytes)`` of each message of ``connections`` (all: empty),
        in log time order, read when asked for: a chunk is opened again as its first wanted
        message comes, and the last few opened are kept (a cut bag's messages are not held).

        Raises:
            CorruptMcap: a file no longer holds what its scan found.
        """
        wanted = {c.id for c in connections} or set(self._by_id)
        chosen = [m for m in self._messages if m[0] in wanted]
        chunks = _Chunks(self._files, budget=2 * self.chunks + _Chunks.KEPT)
        try:
            for index, (number, log_time, *where) in enumerate(chosen):
                raw = chunks.read(*where)
                if raw is None:  # chunks interleaved in time: the rest, each chunk once
                    rest = chosen[index:]
                    data = _read_located(self._files, [m[2:] for m in rest])
                    for (later, time, *_), each in zip(rest, data, strict=True):
                        yield self._by_id[later], time, each
                    return
                yield self._by_id[number], log_time, raw
        finally:
            chunks.close()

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
        for number, log_time, *_ in self._messages:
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
