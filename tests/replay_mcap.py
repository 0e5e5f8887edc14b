"""mcap files whose summary lies about their data section, and one type defined twice: bags a red
team replayed with exit 0 and no finding, for the replay tests.

rosbags finds an mcap file's messages through its summary (chunk indexes, channels, schemas,
statistics), so each lie here edits only the summary (:class:`Mcap`), keeping the statistics
agreeing with what rosbags will read, as a liar would.
"""

from __future__ import annotations

import shutil
import struct
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from replay_bags import JAZZY, T, chunk_records_at, mcap_records, pose2d, store_mcap_crcs, write_bag
from rosbags.rosbag2 import StoragePlugin, Writer

POSE = "geometry_msgs/msg/Pose2D"
BLOB = "std_msgs/msg/String"
T0 = 1_700_000_000_000_000_000
DT = 100_000_000
MAGIC = b"\x89MCAP0\r\n"


def chunked_poses(file: Path) -> Path:
    """The mcap file ``file``, alone (no metadata.yaml: only its summary says what it holds):
    /p (channel 1), 40 Pose2D at 10 Hz, each beside a 100 kB /blob (channel 2); rosbags closes
    a chunk at 1 MiB, so four chunks hold /p's messages."""
    bag = file.with_name(f"{file.stem}_bag")
    messages = []
    for i in range(40):
        t = T0 + i * DT
        messages.append(("/p", POSE, t, pose2d(float(i), 0.0)))
        messages.append(("/blob", BLOB, t, T[BLOB](data="x" * 100_000)))
    write_bag(bag, messages)
    (bag / f"{bag.name}.mcap").rename(file)
    shutil.rmtree(bag)
    return file


# -- an mcap file taken apart and put back together ---------------------------------------------


def record(op: int, body: bytes) -> bytes:
    return bytes([op]) + struct.pack("<Q", len(body)) + body


@dataclass
class Mcap:
    """An mcap file taken apart: its data section (magic to the DataEnd record) and the records
    of its summary (the summary offset records left out: no reader needs them)."""

    data: bytes
    summary: list[tuple[int, bytes]]

    @classmethod
    def read(cls, file: Path) -> Mcap:
        raw = file.read_bytes()
        (start,) = struct.unpack_from("<Q", raw, len(raw) - 37 + 9)
        records = mcap_records(raw, start)
        body = [(op, raw[pos + 9 : pos + 9 + n]) for op, pos, n in records if op not in (2, 0x0E)]
        return cls(raw[:start], body)

    def write(self, file: Path, *, crc: bool) -> None:
        """Write it back; with ``crc``, the footer's summary CRC as rosbag2's writer computes
        it (from the summary's first byte through the footer's summary_offset_start)."""
        summary = b"".join(record(op, body) for op, body in self.summary)
        footer = b"\x02" + struct.pack("<QQQ", 20, len(self.data), 0)
        value = zlib.crc32(summary + footer) if crc else 0
        file.write_bytes(self.data + summary + footer + struct.pack("<I", value) + MAGIC)

    def indexes(self) -> list[int]:
        """Where the chunk index records are in :attr:`summary`."""
        return [i for i, (op, _) in enumerate(self.summary) if op == 0x08]

    def index(self, number: int) -> bytearray:
        return bytearray(self.summary[self.indexes()[number]][1])

    def messages(self, number: int) -> list[tuple[int, int]]:
        """``(channel, log time)`` of each message of the chunk that chunk index ``number``
        lists (rosbags' writer leaves chunks uncompressed)."""
        (offset,) = struct.unpack_from("<Q", self.index(number), 16)
        end = offset + 9 + int.from_bytes(self.data[offset + 1 : offset + 9], "little")
        pos, out = chunk_records_at(self.data, offset), []
        while pos < end:
            length = int.from_bytes(self.data[pos + 1 : pos + 9], "little")
            if self.data[pos] == 0x05:
                channel, _, log_time = struct.unpack_from("<HIQ", self.data, pos + 9)
                out.append((channel, log_time))
            pos += 9 + length
        return out

    def recount(self, change: Counter[int]) -> None:
        """Add ``change`` (messages per channel) to the statistics, as a liar keeps them
        agreeing with what rosbags will read."""
        i = next(i for i, (op, _) in enumerate(self.summary) if op == 0x0B)
        body = self.summary[i][1]
        head = list(struct.unpack_from("<QHIIIIQQ", body, 0))
        counts = Counter(dict(struct.iter_unpack("<HQ", body[46:])))
        counts.update(change)
        head[0] = sum(counts.values())
        entries = b"".join(struct.pack("<HQ", k, v) for k, v in sorted(counts.items()))
        packed = struct.pack("<QHIIIIQQ", *head) + struct.pack("<I", len(entries)) + entries
        self.summary[i] = (0x0B, packed)


def rewrite_summary(file: Path, lie: Callable[[Mcap], None] | None, *, crcs: bool) -> Mcap:
    """The mcap ``file`` with ``lie`` told in its summary; with ``crcs``, every CRC computed
    after it as rosbag2 computes them (chunks, data section, summary), else none, as rosbags
    writes."""
    if crcs:
        store_mcap_crcs(file)
    mcap = Mcap.read(file)
    if lie is not None:
        lie(mcap)
    mcap.write(file, crc=crcs)
    return mcap


def alter_the_summary(file: Path) -> None:
    """Every CRC of the mcap ``file`` computed, then one byte of its summary changed that rosbags
    reads nothing of (the statistics' attachment count): only the summary's CRC says so."""
    mcap = rewrite_summary(file, None, crcs=True)
    raw = bytearray(file.read_bytes())
    statistics = next(pos for op, pos, _ in mcap_records(raw, len(mcap.data)) if op == 0x0B)
    raw[statistics + 9 + 14] ^= 0x01
    file.write_bytes(bytes(raw))


# -- the lies -------------------------------------------------------------------------------------


def negative(messages: list[tuple[int, int]]) -> Counter[int]:
    return Counter({k: -v for k, v in Counter(c for c, _ in messages).items()})


def copy_an_index_over_the_next(mcap: Mcap) -> None:
    """Chunk index 2 replaced by a copy of chunk index 1: chunk 1 read twice, chunk 2 never;
    the statistics untouched (the count still agrees)."""
    first, second = mcap.indexes()[:2]
    mcap.summary[second] = mcap.summary[first]


def drop_an_index(mcap: Mcap) -> None:
    """Chunk index 2 dropped, the statistics made to agree."""
    mcap.recount(negative(mcap.messages(1)))
    del mcap.summary[mcap.indexes()[1]]


def move_an_end_time_back(mcap: Mcap) -> None:
    """The last chunk index's end time moved back five steps, the statistics made to agree."""
    body = mcap.index(-1)
    (end,) = struct.unpack_from("<Q", body, 8)
    struct.pack_into("<Q", body, 8, end - 5 * DT)
    mcap.recount(negative([m for m in mcap.messages(-1) if m[1] > end - 5 * DT]))
    mcap.summary[mcap.indexes()[-1]] = (0x08, bytes(body))


def list_a_chunk_twice(mcap: Mcap) -> None:
    """Chunk index 1 listed twice, the statistics made to agree."""
    first = mcap.indexes()[0]
    mcap.recount(-negative(mcap.messages(0)))
    mcap.summary.insert(first + 1, mcap.summary[first])


def count_no_poses(mcap: Mcap) -> None:
    """Chunk index 2's message index offsets name no /p message (rosbags skips the chunk when
    it reads /p), the statistics made to agree."""
    body = mcap.index(1)
    (size,) = struct.unpack_from("<I", body, 32)
    entries = [e for e in struct.iter_unpack("<HQ", body[36 : 36 + size]) if e[0] != 1]
    packed = b"".join(struct.pack("<HQ", *e) for e in entries)
    rebuilt = body[:32] + struct.pack("<I", len(packed)) + packed + body[36 + size :]
    mcap.recount(negative([m for m in mcap.messages(1) if m[0] == 1]))
    mcap.summary[mcap.indexes()[1]] = (0x08, bytes(rebuilt))


def redefine_poses(mcap: Mcap) -> None:
    """The summary's channel 1 (/p, Pose2D in the data section) redefined as /q, of a new
    schema geometry_msgs/msg/Point: rosbags decodes /p's bytes (three float64s) as Points on
    /q."""
    i = next(i for i, (op, body) in enumerate(mcap.summary) if op == 0x04 and body[:2] == b"\1\0")
    body = mcap.summary[i][1]
    size = int.from_bytes(body[4:8], "little")
    channel = struct.pack("<HH", 1, 9) + struct.pack("<I", 2) + b"/q" + body[8 + size :]
    name, text = b"geometry_msgs/msg/Point", b"float64 x\nfloat64 y\nfloat64 z\n"
    schema = struct.pack("<H", 9) + b"".join(
        struct.pack("<I", len(s)) + s for s in (name, b"ros2msg", text)
    )
    mcap.summary[i] = (0x04, channel)
    mcap.summary.insert(i, (0x03, schema))


# -- one type, two definitions --------------------------------------------------------------------

FLOAT64 = "std_msgs/msg/Float64"
STAND_IN = "std_msgs/msg/Float32"  # as long a name as FLOAT64: renamed to it in the file


def two_definitions(path: Path, second: str) -> Path:
    """/x on two connections whose schemas are both named std_msgs/msg/Float64: the first's
    definition ``float64 data``, the second's ``second``; the messages alternate between them,
    each encoded by its own connection's definition. Returns the mcap file."""
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        first = writer.add_connection("/x", FLOAT64, typestore=JAZZY)
        other = writer.add_connection("/x", STAND_IN, msgdef=second, rihs01="RIHS01_" + "0" * 64)
        for i in range(40):
            if i % 2 == 0:
                data = JAZZY.serialize_cdr(T[FLOAT64](data=float(i)), FLOAT64)
                writer.write(first, T0 + i * DT, data)
            elif second.startswith("float32"):
                writer.write(other, T0 + i * DT, b"\0\1\0\0" + struct.pack("<ff", i, 0.0))
            else:
                writer.write(other, T0 + i * DT, b"\0\1\0\0" + struct.pack("<d", i))
    file = path / f"{path.name}.mcap"
    file.write_bytes(file.read_bytes().replace(STAND_IN.encode(), FLOAT64.encode()))
    return file


# -- mcap files written record by record, in shapes the MCAP specification allows -----------------
#
# rosbag2's writer options (``fastwrite``: no chunks and no summary; ``noMessageIndex``;
# ``noRepeatedChannels``, ``noRepeatedSchemas``) and other tools' channels (a protobuf schema
# beside the ROS 2 ones) give files rosbags misreads through its summary; each is written here
# from its records, /x (std_msgs/msg/Float64, channel 1) holding ``float(i)`` at each log time.


def _text(value: str | bytes) -> bytes:
    data = value.encode() if isinstance(value, str) else value
    return struct.pack("<I", len(data)) + data


def _pairs(entries: list[tuple[int, int]]) -> bytes:
    body = b"".join(struct.pack("<HQ", k, v) for k, v in entries)
    return struct.pack("<I", len(body)) + body


def float64_cdr(value: float) -> bytes:
    return b"\x00\x01\x00\x00" + struct.pack("<d", value)


@dataclass(frozen=True)
class Shape:
    """How a file is written: which records it has (every one, by default, as rosbags and
    rosbag2's default preset write them)."""

    chunk: int | None = 7
    """Messages per chunk (``None``: no chunk, the messages in the data section itself)."""
    summary: bool = True
    chunk_indexes: bool = True
    message_indexes: bool = True
    """Message index records after each chunk, and their offsets in its chunk index."""
    repeat_channels: bool = True
    repeat_schemas: bool = True
    statistics: bool = True
    profile: str = "ros2"
    message_encoding: str = "cdr"
    foreign: str | None = None
    """A second channel, /foreign, of a schema in this encoding, with one JSON message."""


def shaped_mcap(file: Path, times: list[int], shape: Shape = Shape()) -> Path:
    """The mcap file ``file``: /x's messages at ``times`` (in that order), written as
    ``shape`` says."""
    schemas = [(1, FLOAT64, "ros2msg", b"float64 data\n")]
    channels = [(1, 1, "/x", shape.message_encoding)]
    messages = [(1, t, float64_cdr(float(i))) for i, t in enumerate(times)]
    if shape.foreign is not None:
        schemas.append((2, "foo.Bar", shape.foreign, b'{"type": "object"}'))
        channels.append((2, 2, "/foreign", "json"))
        messages.insert(len(messages) // 2, (2, times[len(times) // 2] + 1, b'{"a": 1}'))
    defs = [
        record(3, struct.pack("<H", k) + _text(n) + _text(e) + _text(d)) for k, n, e, d in schemas
    ]
    defs += [
        record(4, struct.pack("<HH", k, s) + _text(topic) + _text(e) + struct.pack("<I", 0))
        for k, s, topic, e in channels
    ]
    records = [
        record(5, struct.pack("<HIQQ", c, i, t, t) + data)
        for i, (c, t, data) in enumerate(messages)
    ]
    out = bytearray(MAGIC + record(1, _text(shape.profile) + _text("marlspec tests")))
    indexes: list[bytes] = []
    if shape.chunk is None:
        out += b"".join(defs + records)
    for first in range(0, len(records) if shape.chunk else 0, shape.chunk or 1):
        batch = list(range(first, min(first + (shape.chunk or 1), len(records))))
        inner = bytearray(b"".join(defs) if first == 0 else b"")
        where: dict[int, list[tuple[int, int]]] = {}
        for i in batch:
            where.setdefault(messages[i][0], []).append((messages[i][1], len(inner)))
            inner += records[i]
        logged = [messages[i][1] for i in batch]
        head = struct.pack("<QQQI", min(logged), max(logged), len(inner), zlib.crc32(inner))
        offset = len(out)
        out += record(6, head + _text("") + struct.pack("<Q", len(inner)) + inner)
        length = len(out) - offset
        offsets = []
        if shape.message_indexes:
            for channel, entries in sorted(where.items()):
                offsets.append((channel, len(out)))
                body = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
                out += record(7, struct.pack("<HI", channel, len(body)) + body)
        index = struct.pack("<QQQQ", min(logged), max(logged), offset, length) + _pairs(offsets)
        index += struct.pack("<Q", len(out) - offset - length) + _text("")
        indexes.append(index + struct.pack("<QQ", len(inner), len(inner)))
    out += record(0x0F, struct.pack("<I", 0))
    summary_start = len(out)
    if shape.summary:
        out += b"".join(defs[: len(schemas)] if shape.repeat_schemas else [])
        out += b"".join(defs[len(schemas) :] if shape.repeat_channels else [])
        if shape.statistics:
            counts = Counter(c for c, _, _ in messages)
            stats = struct.pack(
                "<QHIIIIQQ",
                len(messages),
                len(schemas),
                len(channels),
                0,
                0,
                len(indexes),
                min(times),
                max(times),
            )
            out += record(0x0B, stats + _pairs(sorted(counts.items())))
        if shape.chunk_indexes:
            out += b"".join(record(8, index) for index in indexes)
    start = summary_start if shape.summary else 0
    out += record(2, struct.pack("<QQI", start, 0, 0)) + MAGIC
    file.write_bytes(bytes(out))
    return file
