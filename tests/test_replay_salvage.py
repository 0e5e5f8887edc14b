"""Damaged bags: a cut mcap replays its intact chunks with a BAG-8 warning saying what was lost;
a chunk or data section that fails its CRC is a BAG-1 finding; sqlite3 has no checksum."""

from __future__ import annotations

import json
import re
from pathlib import Path

from replay_bags import (
    ODOMETRY_MAPPING,
    first_message_payload,
    mcap_records,
    store_mcap_crcs,
    write_odometry,
)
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
