"""What rosbag2 plays, marlspec replays: the storage's messages whatever QoS metadata.yaml
gives, and split storage files without metadata.yaml, each with a BAG-10 warning."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from replay_bags import ODOMETRY_MAPPING, write_odometry
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from marlspec.cli import main
from marlspec.replay import replay_bag


def odometry(tmp: Path, storage: str) -> Path:
    bag = tmp / f"odom_{storage}"
    write_odometry(bag, storage, seconds=2.0)
    return bag


def disagree_on_qos(bag: Path) -> None:
    """Write the metadata's QoS the way rosbag2's own talker bags do: another profile than the
    storage files hold."""
    meta = bag / "metadata.yaml"
    text = meta.read_text(encoding="utf-8")
    changed = text.replace("reliability: 1", "reliability: 2", 1)
    if changed == text:
        changed = text.replace("reliability: reliable", "reliability: best_effort", 1)
    assert changed != text
    meta.write_text(changed, encoding="utf-8")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_metadata_qos_that_disagree_replay_what_the_storage_holds(tmp_path, storage):
    bag = odometry(tmp_path, storage)
    before = replay_bag(bag, ODOMETRY_MAPPING)
    assert before.findings == ()
    disagree_on_qos(bag)
    with Reader(bag) as reader:  # rosbags alone reads nothing of the topic
        odom = [c for c in reader.connections if c.topic == "/odom"]
        assert not list(reader.messages(odom))
    after = replay_bag(bag, ODOMETRY_MAPPING)
    assert [f.clause for f in after.findings] == ["BAG-10"]
    assert "/odom" in after.findings[0].message
    assert after.report().passed
    assert (after.transitions, after.digest) == (before.transitions, before.digest)


def split(src: Path, dst: Path, parts: int) -> list[str]:
    """The messages of ``src`` in ``parts`` storage files ``dst/dst_<k>.mcap``, no metadata."""
    with Reader(src) as reader:
        conns = list(reader.connections)
        messages = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    dst.mkdir()
    names = []
    size = -(-len(messages) // parts)
    for k in range(parts):
        part = dst.parent / f"part_{k}"
        with Writer(part, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            out = {
                c.topic: writer.add_connection(
                    c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest
                )
                for c in conns
            }
            for topic, t, d in messages[k * size : (k + 1) * size]:
                writer.write(out[topic], t, d)
        name = f"{dst.name}_{k}.mcap"
        shutil.move(part / f"part_{k}.mcap", dst / name)
        names.append(name)
    return names


def test_a_split_bag_without_metadata_replays_its_files_in_file_order(tmp_path, capsys):
    bag = odometry(tmp_path, "mcap")
    whole = replay_bag(bag, ODOMETRY_MAPPING)
    names = split(bag, tmp_path / "split", 11)
    result = replay_bag(tmp_path / "split", ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-10"]
    assert ", ".join(names) in result.findings[0].message  # _0 ... _9, _10: the split order
    assert (result.transitions, result.digest) == (whole.transitions, whole.digest)
    code = main(["bag", "info", str(tmp_path / "split"), "--json", "-"])
    info = json.loads(capsys.readouterr().out)
    assert code == 0
    assert any("BAG-10" in w for w in info["warnings"])
    assert {t["name"]: t["read"] for t in info["topics"]}["/odom"] == 60


def test_a_directory_without_metadata_or_storage_files_is_a_usage_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x", encoding="utf-8")
    assert main(["replay", str(tmp_path / "empty"), "--mapping", str(ODOMETRY_MAPPING)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_a_split_bag_cut_in_a_middle_file_replays_only_the_files_before_the_cut(tmp_path):
    """The files after the cut are left out: joined to the ones before, they would bridge the
    lost messages with transitions that never happened."""
    bag = odometry(tmp_path, "mcap")
    names = split(bag, tmp_path / "split", 6)
    before = tmp_path / "before"
    before.mkdir()
    for name in names[:3]:
        shutil.copy(tmp_path / "split" / name, before / name)
    expected = replay_bag(before, ODOMETRY_MAPPING)
    assert [f.clause for f in expected.findings] == ["BAG-10"]
    cut = tmp_path / "split" / names[3]
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 2])
    result = replay_bag(tmp_path / "split", ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-8", "BAG-10"]
    assert "left out" in result.findings[0].message
    assert (result.transitions, result.digest) == (expected.transitions, expected.digest)
