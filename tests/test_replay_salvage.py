"""Damaged bags: a cut mcap replays its intact chunks with a BAG-8 warning saying what was lost;
a chunk or data section that fails its CRC is a BAG-1 finding; sqlite3 has no checksum."""

from __future__ import annotations

import json
import re
from pathlib import Path

from replay_bags import (
    JAZZY,
    ODOMETRY_MAPPING,
    T,
    first_message_payload,
    mcap_records,
    pose2d,
    store_mcap_crcs,
    write_odometry,
)
from replay_mcap import BLOB, DT, POSE, T0
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from marlspec.cli import main
from marlspec.replay import replay_bag


def long_mcap(tmp: Path) -> Path:
    """An odometry bag of three chunks (rosbags closes a chunk at 1 MiB)."""
    bag = tmp / "long"
    write_odometry(bag, "mcap", seconds=100.0)
    return bag


def chunks(data: bytes) -> list[tuple[int, int]]:
    return [(pos, length) for op, pos, length in mcap_records(data) if op == 0x06]


def test_a_cut_mcap_replays_its_intact_chunks_like_a_bag_of_just_those(tmp_path):
    bag = long_mcap(tmp_path)
    file = bag / "long.mcap"
    data = file.read_bytes()
    (first, _), (second, _), *_ = chunks(data)
    first_end = int.from_bytes(data[first + 9 + 8 : first + 9 + 16], "little")
    prefix = prefix_bag(bag, tmp_path / "prefix", first_end)
    with Reader(bag) as reader:
        total = {c.topic: c.msgcount for c in reader.connections}
    cut = second + 1000  # inside the second chunk
    file.write_bytes(data[:cut])
    result = replay_bag(bag, ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-8"]
    assert result.report().passed  # a SHOULD: the prefix is a true history
    message = result.findings[0].message
    assert f"ends at byte {cut}" in message
    assert f"at byte {second}" in message
    lost = {t: int(n) for t, n in re.findall(r"(/\w+): (\d+)", message.split("lost", 1)[1])}
    assert set(lost) == {"/odom", "/tf"}

    # the same replay as a complete bag of the first chunk's messages
    expected = replay_bag(prefix, ODOMETRY_MAPPING)
    assert expected.findings == ()
    assert result.transitions > 0
    assert (result.transitions, result.digest) == (expected.transitions, expected.digest)
    with Reader(prefix) as reader:
        kept = {c.topic: c.msgcount for c in reader.connections}
    assert {t: total[t] - n for t, n in lost.items()} == kept


def prefix_bag(src: Path, dst: Path, last: int) -> Path:
    """A complete bag of the messages of ``src`` logged up to ``last``."""
    with Reader(src) as reader:
        conns = list(reader.connections)
        msgs = [(c.topic, t, bytes(d)) for c, t, d in reader.messages() if t <= last]
    with Writer(dst, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        out = {
            c.topic: writer.add_connection(
                c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest
            )
            for c in conns
        }
        for topic, t, d in msgs:
            writer.write(out[topic], t, d)
    return dst


def test_a_cut_single_mcap_file_says_the_loss_is_unknown_and_the_cli_warns(tmp_path, capsys):
    bag = long_mcap(tmp_path)
    file = bag / "long.mcap"
    data = file.read_bytes()
    lone = tmp_path / "lone.mcap"
    lone.write_bytes(data[: chunks(data)[1][0] + 50])
    code = main(["replay", str(lone), "--mapping", str(ODOMETRY_MAPPING), "--json", "-"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [w["clause"] for w in out["warnings"]] == ["BAG-8"]
    assert "unknown" in out["warnings"][0]["message"]
    assert out["transitions"] > 0


def test_a_bag_cut_inside_its_only_chunk_is_unreadable(tmp_path):
    bag = tmp_path / "short"
    write_odometry(bag, "mcap", seconds=1.0)
    file = bag / "short.mcap"
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2])
    result = replay_bag(bag, ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-1"]
    assert result.transitions == 0


def test_bag_info_warns_about_a_cut_bag(tmp_path, capsys):
    bag = long_mcap(tmp_path)
    file = bag / "long.mcap"
    data = file.read_bytes()
    file.write_bytes(data[: chunks(data)[1][0] + 50])
    assert main(["bag", "info", str(bag), "--json", "-"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert any("BAG-8" in w for w in out["warnings"])


def flip(data: bytes, offset: int) -> bytes:
    raw = bytearray(data)
    raw[offset] ^= 0x01
    return bytes(raw)


def test_a_flipped_bit_in_a_chunk_with_a_crc_is_a_bag_1_finding(tmp_path):
    bag = tmp_path / "crc"
    write_odometry(bag, "mcap", seconds=1.0)
    file = bag / "crc.mcap"
    store_mcap_crcs(file, data_section=False)
    assert replay_bag(bag, ODOMETRY_MAPPING).findings == ()  # the CRCs are right
    offset, _ = first_message_payload(file.read_bytes())
    file.write_bytes(flip(file.read_bytes(), offset + 40))
    result = replay_bag(bag, ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-1"]
    assert "checksum" in result.findings[0].message.lower()


def test_a_flipped_bit_under_the_data_section_crc_is_a_bag_1_finding(tmp_path):
    bag = tmp_path / "crc"
    write_odometry(bag, "mcap", seconds=1.0)
    file = bag / "crc.mcap"
    store_mcap_crcs(file, chunks=False)
    assert replay_bag(bag, ODOMETRY_MAPPING).findings == ()
    offset, length = first_message_payload(file.read_bytes())
    file.write_bytes(flip(file.read_bytes(), offset + length - 1))  # a covariance value
    result = replay_bag(bag, ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-1"]
    assert "data section" in result.findings[0].message


def test_a_cut_bag_whose_intact_chunk_fails_its_crc_is_a_bag_1_finding(tmp_path):
    bag = long_mcap(tmp_path)
    file = bag / "long.mcap"
    store_mcap_crcs(file, data_section=False)
    data = file.read_bytes()
    offset, _ = first_message_payload(data)
    file.write_bytes(flip(data, offset + 40)[: chunks(data)[1][0] + 50])
    result = replay_bag(bag, ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-1"]
    assert "CRC" in result.findings[0].message


def test_a_flipped_bit_in_a_sqlite3_message_passes_with_another_digest(tmp_path):
    """sqlite3 stores no checksum of a message: documented (docs/replay.md), not detectable."""
    bag = tmp_path / "db"
    write_odometry(bag, "sqlite3", seconds=1.0)
    before = replay_bag(bag, ODOMETRY_MAPPING)
    file = bag / "db.db3"
    with Reader(bag) as reader:
        payload = [bytes(d) for c, _, d in reader.messages() if c.topic == "/odom"][10]
    raw = file.read_bytes()
    at = raw.index(payload)
    x = _offset_of_position_x(payload)
    file.write_bytes(flip(raw, at + x + 6))
    after = replay_bag(bag, ODOMETRY_MAPPING)
    assert after.findings == ()
    assert after.transitions == before.transitions
    assert after.digest != before.digest


def _offset_of_position_x(payload: bytes) -> int:
    from replay_bags import JAZZY

    msg = JAZZY.deserialize_cdr(payload, "nav_msgs/msg/Odometry")
    msg.pose.pose.position.x += 1.0
    changed = JAZZY.serialize_cdr(msg, "nav_msgs/msg/Odometry")
    return next(i for i, (a, b) in enumerate(zip(payload, changed, strict=True)) if a != b)


def blob_bag(tmp: Path, order: list[int]) -> tuple[Path, list[tuple[int, bytes]]]:
    """A bag of ``len(order)`` /p poses, each written beside a 100 kB /blob (rosbags closes a
    chunk at 1 MiB: ten pairs a chunk), the i-th pair written with log time ``order[i]``; cut inside
    its last chunk. Also the (log time, bytes) of every /p written into an intact chunk, in
    time order."""
    bag = tmp / "blobs"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        pose = writer.add_connection("/p", POSE, typestore=JAZZY)
        blob = writer.add_connection("/blob", BLOB, typestore=JAZZY)
        written = []
        for i, k in enumerate(order):
            data = JAZZY.serialize_cdr(pose2d(float(i), 0.0), POSE)
            writer.write(pose, T0 + k * DT, data)
            writer.write(blob, T0 + k * DT, JAZZY.serialize_cdr(T[BLOB](data="x" * 100_000), BLOB))
            written.append((T0 + k * DT, bytes(data)))
    file = bag / "blobs.mcap"
    data = file.read_bytes()
    *_, (last, _) = chunks(data)
    file.write_bytes(data[: last + 1000])
    return bag, written


def intact(bag: Path, written: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
    """Those of ``written`` that a salvage keeps: logged before the cut chunk's first time."""
    from marlspec.replay.bagopen import open_bag

    with open_bag(bag) as opened:
        cutoff = opened.salvaged.cutoff
    return sorted(m for m in written if m[0] < cutoff)


def test_a_cut_bag_is_read_without_holding_the_topics_nobody_replays(tmp_path):
    # the salvage read the whole file into memory and kept a copy of every message: a 20 MB
    # cut bag of camera-sized messages peaked past 40 MB to replay a topic of poses
    import tracemalloc

    from marlspec.replay.bagopen import open_bag

    bag, _ = blob_bag(tmp_path, list(range(200)))
    size = (bag / "blobs.mcap").stat().st_size
    tracemalloc.start()
    try:
        with open_bag(bag) as opened:
            poses = opened.read(["/p"])
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(poses) > 150
    assert peak < size / 4, (peak, size)  # a chunk or two at a time, not the file


def test_messages_of_chunks_that_overlap_in_time_come_in_time_order_and_whole(tmp_path):
    # every chunk holds messages from the whole time range: read in time order, each message
    # is in another chunk than the last (past the few kept open, the rest is read at once)
    order = [(i * 37) % 100 for i in range(100)]
    bag, written = blob_bag(tmp_path, order)
    from marlspec.replay.bagopen import open_bag

    expected = intact(bag, written)
    with open_bag(bag) as opened:
        poses = [(m[0], m[2]) for m in opened.read(["/p"])]
        assert opened.salvaged.chunks >= 8
    assert len(expected) > 50
    assert poses == expected
