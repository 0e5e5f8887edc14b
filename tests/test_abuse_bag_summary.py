"""An mcap summary that lies about its data section, and one type defined twice, differently: a
red team's bags that replayed with exit 0 and no finding. rosbags finds an mcap file's messages
through its summary (chunk indexes, channels, schemas), so a summary that disagrees with the data
section (or fails its CRC) is BAG-1; two definitions of one type are BAG-3. The honest bag next
to each lie passes."""

from __future__ import annotations

import json
import shutil
import struct
import zlib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from replay_bags import JAZZY, T, chunk_records_at, mcap_records, pose2d, store_mcap_crcs, write_bag
from rosbags.rosbag2 import StoragePlugin, Writer

from marlspec.cli import main
from marlspec.replay import ReplayResult, replay_bag

POSE = "geometry_msgs/msg/Pose2D"
BLOB = "std_msgs/msg/String"
T0 = 1_700_000_000_000_000_000
DT = 100_000_000
MAGIC = b"\x89MCAP0\r\n"

POSE_MAPPING = """\
[step]
rule = "driver"
topic = "/p"
[agents.robot]
[[agents.robot.observation]]
topic = "/p"
fields = ["x", "y"]
"""

DATA_MAPPING = """\
[step]
rule = "driver"
topic = "{topic}"
[agents.robot]
[[agents.robot.observation]]
topic = "{topic}"
fields = ["data"]
"""


def mapping(tmp: Path, text: str) -> Path:
    path = tmp / "mapping.toml"
    path.write_text(text, encoding="utf-8")
    return path


def clauses(result: ReplayResult) -> list[str]:
    return [f.clause for f in result.findings]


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


def negative(messages: list[tuple[int, int]]) -> Counter[int]:
    return Counter({k: -v for k, v in Counter(c for c, _ in messages).items()})


# -- the lies -------------------------------------------------------------------------------------


def copy_over_the_next(mcap: Mcap) -> None:
    """Chunk index 2 replaced by a copy of chunk index 1: chunk 1 read twice, chunk 2 never;
    the statistics untouched (the count still agrees)."""
    first, second = mcap.indexes()[:2]
    mcap.summary[second] = mcap.summary[first]


def drop_one(mcap: Mcap) -> None:
    """Chunk index 2 dropped, the statistics made to agree."""
    mcap.recount(negative(mcap.messages(1)))
    del mcap.summary[mcap.indexes()[1]]


def move_the_end_back(mcap: Mcap) -> None:
    """The last chunk index's end time moved back five steps, the statistics made to agree."""
    body = mcap.index(-1)
    (end,) = struct.unpack_from("<Q", body, 8)
    struct.pack_into("<Q", body, 8, end - 5 * DT)
    mcap.recount(negative([m for m in mcap.messages(-1) if m[1] > end - 5 * DT]))
    mcap.summary[mcap.indexes()[-1]] = (0x08, bytes(body))


def list_twice(mcap: Mcap) -> None:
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


LIES: dict[str, Callable[[Mcap], None]] = {
    "a chunk index replaced by a copy of another": copy_over_the_next,
    "a chunk index dropped, the statistics adjusted": drop_one,
    "an end time moved back, the statistics adjusted": move_the_end_back,
    "a chunk listed twice, the statistics adjusted": list_twice,
    "a channel counted on no message of a chunk": count_no_poses,
}


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """/p (channel 1): 40 Pose2D at 10 Hz, each beside a 100 kB /blob (channel 2); rosbags
    closes a chunk at 1 MiB, so four chunks hold /p's messages."""
    bag = tmp_path_factory.mktemp("written") / "bag"
    messages = []
    for i in range(40):
        t = T0 + i * DT
        messages.append(("/p", POSE, t, pose2d(float(i), 0.0)))
        messages.append(("/blob", BLOB, t, T[BLOB](data="x" * 100_000)))
    write_bag(bag, messages)
    return bag / "bag.mcap"


@pytest.fixture
def file(written: Path, tmp_path: Path) -> Path:
    """A copy of the honest bag's mcap file, replayed on its own (no metadata.yaml: only the
    summary says what the file holds)."""
    return Path(shutil.copy(written, tmp_path / "bag.mcap"))


def rewrite(file: Path, lie: Callable[[Mcap], None] | None, *, crcs: bool) -> Mcap:
    """The file with ``lie`` told in its summary; with ``crcs``, every CRC computed after it
    as rosbag2 computes them (chunks, data section, summary), else none, as rosbags writes."""
    if crcs:
        store_mcap_crcs(file)
    mcap = Mcap.read(file)
    if lie is not None:
        lie(mcap)
    mcap.write(file, crc=crcs)
    return mcap


def test_the_written_bag_has_four_chunks_of_poses(file):
    mcap = Mcap.read(file)
    assert len(mcap.indexes()) == 4
    assert all(any(c == 1 for c, _ in mcap.messages(n)) for n in range(4))


@pytest.mark.parametrize("crcs", [False, True], ids=["no CRCs", "every CRC"])
def test_the_honest_summary_passes_replay_and_bag_info(file, tmp_path, capsys, crcs):
    rewrite(file, None, crcs=crcs)
    pose = mapping(tmp_path, POSE_MAPPING)
    result = replay_bag(file, pose)
    assert clauses(result) == []
    assert result.transitions == 39
    assert main(["replay", str(file), "--mapping", str(pose)]) == 0
    assert main(["bag", "info", str(file), "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []


@pytest.mark.parametrize("crcs", [False, True], ids=["no CRCs", "every CRC"])
@pytest.mark.parametrize("lie", list(LIES))
def test_a_summary_that_lies_about_the_chunks_is_bag1(file, tmp_path, capsys, lie, crcs):
    rewrite(file, LIES[lie], crcs=crcs)
    pose = mapping(tmp_path, POSE_MAPPING)
    result = replay_bag(file, pose)
    assert clauses(result) == ["BAG-1"]
    assert file.name in result.findings[0].message
    assert main(["replay", str(file), "--mapping", str(pose)]) == 1
    assert main(["bag", "info", str(file)]) == 1
    assert "BAG-1" in capsys.readouterr().err


def test_a_chunk_listed_twice_is_named_by_its_offset(file, tmp_path):
    mcap = rewrite(file, list_twice, crcs=False)
    (offset,) = struct.unpack_from("<Q", mcap.index(0), 16)
    result = replay_bag(file, mapping(tmp_path, POSE_MAPPING))
    assert clauses(result) == ["BAG-1"]
    assert f"byte {offset}" in result.findings[0].message


def test_a_summary_that_fails_its_crc_is_bag1_though_rosbags_reads_it_right(file, tmp_path):
    mcap = rewrite(file, None, crcs=True)
    raw = bytearray(file.read_bytes())
    statistics = next(pos for op, pos, _ in mcap_records(raw, len(mcap.data)) if op == 0x0B)
    raw[statistics + 9 + 14] ^= 0x01  # its attachment count: nothing rosbags reads
    file.write_bytes(bytes(raw))
    pose = mapping(tmp_path, POSE_MAPPING)
    assert clauses(replay_bag(file, pose)) == ["BAG-1"]
    assert main(["replay", str(file), "--mapping", str(pose)]) == 1
    assert main(["bag", "info", str(file)]) == 1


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


@pytest.mark.parametrize("crcs", [False, True], ids=["no CRCs", "every CRC"])
def test_a_channel_the_summary_redefines_is_bag1(file, tmp_path, capsys, crcs):
    rewrite(file, redefine_poses, crcs=crcs)
    q = mapping(tmp_path, POSE_MAPPING.replace("/p", "/q"))
    result = replay_bag(file, q)
    assert clauses(result) == ["BAG-1"]
    assert main(["replay", str(file), "--mapping", str(q)]) == 1
    assert main(["bag", "info", str(file)]) == 1
    assert "BAG-1" in capsys.readouterr().err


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


def test_one_type_defined_twice_differently_is_bag3_in_replay_and_bag_info(tmp_path, capsys):
    file = two_definitions(tmp_path / "twice", "float32 data\nfloat32 extra\n")
    x = mapping(tmp_path, DATA_MAPPING.format(topic="/x"))
    result = replay_bag(file, x)
    assert clauses(result) == ["BAG-3"]
    assert FLOAT64 in result.findings[0].message
    assert main(["replay", str(file), "--mapping", str(x)]) == 1
    capsys.readouterr()
    assert main(["bag", "info", str(file), "--json", "-"]) == 0  # BAG-3 is a replay's finding
    warnings = json.loads(capsys.readouterr().out)["warnings"]
    assert len(warnings) == 1
    assert "BAG-3" in warnings[0]


def test_one_type_defined_twice_the_same_way_replays(tmp_path, capsys):
    file = two_definitions(tmp_path / "same", "float64 data\n")
    x = mapping(tmp_path, DATA_MAPPING.format(topic="/x"))
    result = replay_bag(file, x)
    assert clauses(result) == []
    assert result.transitions == 39
    assert main(["replay", str(file), "--mapping", str(x)]) == 0
    capsys.readouterr()
    assert main(["bag", "info", str(file), "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []
