"""Hostile bags found by a red team: each fails with its clause (or is refused with exit 2), never
passes, hangs, allocates without bound or crashes; the honest bag next to it passes."""

from __future__ import annotations

import json
import os
import sqlite3
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from replay_bags import (
    ODOMETRY_MAPPING,
    POSE_MAPPING,
    T,
    alter_a_message,
    clauses,
    mapping_file,
    mcap_records,
    pose2d,
    store_mcap_crcs,
    write_bag,
    write_odometry,
)
from ruamel.yaml import YAML

from marlspec.cli import main
from marlspec.replay import replay_bag
from marlspec.replay.errors import ReplayError

POSE = "geometry_msgs/msg/Pose2D"
T0 = 1_700_000_000_000_000_000

COMMIT_MAPPING = """\
[step]
rule = "commit"
topic = "/c"
field = "data"
[agents.robot]
[[agents.robot.observation]]
topic = "/p"
fields = ["x"]
"""

PERIOD_MAPPING = """\
[step]
rule = "period"
period = 0.001
[agents.robot]
[[agents.robot.observation]]
topic = "/p"
fields = ["x"]
"""


def pose_bag(path: Path, storage: str = "mcap", n: int = 10) -> Path:
    messages = [("/p", POSE, T0 + i * 100_000_000, pose2d(float(i), 0.0)) for i in range(n)]
    return write_bag(path, messages, storage=storage)


def storage_file(bag: Path) -> Path:
    return next(p for p in bag.iterdir() if p.name != "metadata.yaml")


def edit_metadata(bag: Path, change: Callable[[dict[str, Any]], None]) -> None:
    yaml = YAML(typ="safe")
    meta = bag / "metadata.yaml"
    document = yaml.load(meta.read_text(encoding="utf-8"))
    change(document["rosbag2_bagfile_information"])
    with meta.open("w", encoding="utf-8") as out:
        yaml.dump(document, out)


# -- 1a: a storage file listed twice ------------------------------------------------------------


def list_twice(info: dict[str, Any]) -> None:
    info["relative_file_paths"] = info["relative_file_paths"] * 2
    info["files"] = info["files"] * 2
    info["message_count"] *= 2
    for topic in info["topics_with_message_count"]:
        topic["message_count"] *= 2


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_storage_file_listed_twice_is_bag_1_not_every_message_twice(tmp_path, storage):
    bag = pose_bag(tmp_path / "twice", storage)
    pose = mapping_file(tmp_path, POSE_MAPPING)
    assert clauses(replay_bag(bag, pose)) == []
    edit_metadata(bag, list_twice)  # the counts doubled too: they match what rosbags reads
    result = replay_bag(bag, pose)
    assert clauses(result) == ["BAG-1"]
    assert "more than once" in result.findings[0].message
    assert not result.report().passed


# -- 1b, 1c: commit indices at the ends of their integer type -----------------------------------


def commit_bag(path: Path, msgtype: str, commits: list[int]) -> Path:
    messages = []
    for i, commit in enumerate(commits):
        t = T0 + i * 100_000_000
        messages.append(("/p", POSE, t - 1_000, pose2d(float(i), 0.0)))
        messages.append(("/c", msgtype, t, T[msgtype](data=commit)))
    return write_bag(path, messages)


U64 = "std_msgs/msg/UInt64"
I64 = "std_msgs/msg/Int64"
TOP = 2**64 - 1
I_MAX, I_MIN = 2**63 - 1, -(2**63)


@pytest.mark.parametrize(
    ("msgtype", "commits", "expected"),
    [
        pytest.param(U64, [TOP - 2, TOP - 1, TOP, 0, 1, 2], ["BAG-5"], id="uint64-wraps-to-0"),
        pytest.param(U64, [2**63 - 2 + k for k in range(6)], [], id="uint64-crosses-2**63"),
        pytest.param(U64, [5, 6, 7, 4, 5, 6], ["BAG-5"], id="uint64-goes-back"),
        pytest.param(I64, [I_MAX - 2, I_MAX - 1, I_MAX, I_MIN, I_MIN + 1], ["BAG-5"], id="int64"),
        pytest.param(I64, [I_MIN, I_MAX, I_MAX - 1], ["BAG-6", "BAG-5"], id="int64-full-span"),
    ],
)
def test_commit_indices_are_compared_exactly_whatever_their_type(
    tmp_path, msgtype, commits, expected
):
    bag = commit_bag(tmp_path / "commits", msgtype, commits)
    result = replay_bag(bag, mapping_file(tmp_path, COMMIT_MAPPING))
    assert sorted(clauses(result)) == sorted(expected), [str(f) for f in result.findings]
    if "BAG-6" in expected:
        gap = next(f for f in result.findings if f.clause == "BAG-6")
        assert f"{2**64 - 2} commit(s) missing" in gap.message


# -- 1d, 2c: a file-compressed mcap bag ---------------------------------------------------------


def zstd_module() -> Any:
    try:
        from compression import zstd  # type: ignore[import-not-found]
    except ImportError:
        from backports import zstd  # type: ignore[import-not-found,no-redef]
    return zstd


def compress_files(bag: Path) -> None:
    """Turn ``bag`` into a file-compressed bag, as ``ros2 bag record --compression-mode file``
    writes one: each storage file ``NAME.mcap.zstd``."""
    data = storage_file(bag)
    packed = data.with_name(data.name + ".zstd")
    packed.write_bytes(zstd_module().compress(data.read_bytes()))
    data.unlink()

    def change(info: dict[str, Any]) -> None:
        info["compression_format"] = "zstd"
        info["compression_mode"] = "FILE"
        info["relative_file_paths"] = [packed.name]
        for entry in info["files"]:
            entry["path"] = packed.name

    edit_metadata(bag, change)


@pytest.mark.parametrize("altered", [False, True])
def test_a_file_compressed_mcap_is_mcap_and_its_data_section_crc_is_checked(
    tmp_path, capsys, altered
):
    bag = tmp_path / "zodom"
    write_odometry(bag, "mcap", seconds=1.0)
    data = storage_file(bag)
    if altered:
        alter_a_message(data)  # the data section's CRC stored, then a message changed
    else:
        store_mcap_crcs(data, chunks=False)  # the data section's CRC only
    compress_files(bag)
    result = replay_bag(bag, ODOMETRY_MAPPING)
    assert clauses(result) == (["BAG-1"] if altered else [])
    if altered:  # checked on the data rosbags decompressed, never skipped
        assert "zodom.mcap.zstd" in result.findings[0].message
    else:
        assert result.storage == "mcap"
    assert main(["bag", "info", str(bag), "--json", "-"]) == (1 if altered else 0)
    out = capsys.readouterr().out
    if not altered:
        assert json.loads(out)["storage"] == "mcap"


def test_bag_info_reports_a_data_section_that_fails_its_crc_as_replay_does(tmp_path, capsys):
    bag = tmp_path / "crc"
    write_odometry(bag, "mcap", seconds=1.0)
    data = storage_file(bag)
    alter_a_message(data)
    assert clauses(replay_bag(bag, ODOMETRY_MAPPING)) == ["BAG-1"]
    assert main(["bag", "info", str(bag)]) == 1
    assert "BAG-1" in capsys.readouterr().err


# -- 1e, 1f: damage never hides a metadata.yaml rosbags refuses ---------------------------------


def cut_odometry(tmp: Path) -> Path:
    """An odometry bag of three chunks, its file cut inside the second: a BAG-8 warning."""
    bag = tmp / "cut"
    write_odometry(bag, "mcap", seconds=100.0)
    data = storage_file(bag)
    raw = data.read_bytes()
    second = [pos for op, pos, _ in mcap_records(raw) if op == 0x06][1]
    data.write_bytes(raw[: second + 1000])
    return bag


def version_99(info: dict[str, Any]) -> None:
    info["version"] = 99


def key_missing(info: dict[str, Any]) -> None:
    del info["topics_with_message_count"]


def missing_first_file(info: dict[str, Any]) -> None:
    info["relative_file_paths"] = ["cut_0.mcap", *info["relative_file_paths"]]


def not_yaml(bag: Path) -> None:
    (bag / "metadata.yaml").write_text("this: is: not: yaml: [\n", encoding="utf-8")


BROKEN: dict[str, Callable[[Path], None]] = {
    "version-99": lambda bag: edit_metadata(bag, version_99),
    "key-missing": lambda bag: edit_metadata(bag, key_missing),
    "listed-file-missing": lambda bag: edit_metadata(bag, missing_first_file),
    "not-yaml": not_yaml,
}


def test_a_cut_bag_with_sound_metadata_is_a_bag_8_warning(tmp_path):
    assert clauses(replay_bag(cut_odometry(tmp_path), ODOMETRY_MAPPING)) == ["BAG-8"]


@pytest.mark.parametrize("break_it", BROKEN.values(), ids=BROKEN.keys())
def test_a_metadata_yaml_rosbags_refuses_is_bag_1_even_when_a_file_is_also_cut(tmp_path, break_it):
    intact = tmp_path / "intact"
    write_odometry(intact, "mcap", seconds=1.0)
    break_it(intact)
    assert clauses(replay_bag(intact, ODOMETRY_MAPPING)) == ["BAG-1"]
    cut = cut_odometry(tmp_path)
    break_it(cut)
    result = replay_bag(cut, ODOMETRY_MAPPING)
    assert clauses(result) == ["BAG-1"], [str(f) for f in result.findings]
    assert not result.report().passed


# -- 3a: a sqlite3 row with a TEXT timestamp ----------------------------------------------------


def test_a_sqlite3_row_with_a_text_timestamp_is_bag_1_not_an_internal_error(tmp_path, capsys):
    bag = pose_bag(tmp_path / "text", "sqlite3")
    lone = tmp_path / "text.db3"
    storage_file(bag).rename(lone)
    with sqlite3.connect(lone) as db:
        db.execute("update messages set timestamp = 'abc' where id = 3")
    db.close()
    pose = mapping_file(tmp_path, POSE_MAPPING)
    assert clauses(replay_bag(lone, pose)) == ["BAG-1"]
    assert main(["replay", str(lone), "--mapping", str(pose)]) == 1
    assert "BAG-1" in capsys.readouterr().err


# -- 3b: the period rule over a span of log times it cannot hold --------------------------------


def test_a_period_over_a_huge_span_of_log_times_is_refused_before_allocating(tmp_path, capsys):
    messages = [("/p", POSE, 0, pose2d(0.0, 0.0))]  # a clock that was not set yet
    messages += [("/p", POSE, T0 + i * 100_000_000, pose2d(float(i), 0.0)) for i in range(1, 10)]
    bag = write_bag(tmp_path / "span", messages)
    period = mapping_file(tmp_path, PERIOD_MAPPING)
    with pytest.raises(ReplayError, match="step boundaries"):
        replay_bag(bag, period)
    assert main(["replay", str(bag), "--mapping", str(period)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    honest = write_bag(tmp_path / "honest", messages[1:])
    assert clauses(replay_bag(honest, period)) == []


# -- 3c: FIFOs are never opened -----------------------------------------------------------------


def finishes(call: Callable[[], Any], seconds: float = 30.0) -> Any:
    """``call()``'s result; fails (leaving a daemon thread) when it blocks past ``seconds``."""
    out: list[Any] = []
    thread = threading.Thread(target=lambda: out.append(call()), daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), "blocked (a FIFO opened for reading waits for a writer)"
    return out[0]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_given_as_the_bag_is_a_usage_error(tmp_path, capsys):
    fifo = tmp_path / "bag.mcap"
    os.mkfifo(fifo)
    code = finishes(lambda: main(["replay", str(fifo), "--mapping", str(ODOMETRY_MAPPING)]))
    assert code == 2
    assert "not a regular file" in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_bag_whose_storage_file_is_a_fifo_is_bag_1(tmp_path, capsys):
    bag = pose_bag(tmp_path / "fifo")
    data = storage_file(bag)
    data.unlink()
    os.mkfifo(data)
    pose = mapping_file(tmp_path, POSE_MAPPING)
    result = finishes(lambda: replay_bag(bag, pose))
    assert clauses(result) == ["BAG-1"]
    assert finishes(lambda: main(["bag", "info", str(bag)])) == 1
    assert "not a regular file" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["fifo", "dangling-link", "link-loop"])
def test_a_metadata_yaml_that_cannot_be_read_is_bag_1_not_a_bag_without_one(tmp_path, kind):
    bag = pose_bag(tmp_path / "meta")
    meta = bag / "metadata.yaml"
    meta.unlink()
    if kind == "fifo":
        if not hasattr(os, "mkfifo"):
            pytest.skip("no FIFOs here")
        os.mkfifo(meta)
    else:
        meta.symlink_to(meta if kind == "link-loop" else bag / "nowhere.yaml")
    result = finishes(lambda: replay_bag(bag, mapping_file(tmp_path, POSE_MAPPING)))
    assert clauses(result) == ["BAG-1"]


# -- 2a: a usage error leaves no stale report ---------------------------------------------------


def test_a_replay_usage_error_removes_the_report_an_earlier_run_wrote(tmp_path, capsys):
    bag = pose_bag(tmp_path / "good")
    pose = mapping_file(tmp_path, POSE_MAPPING)
    report = tmp_path / "report.json"
    assert main(["replay", str(bag), "--mapping", str(pose), "--json", str(report)]) == 0
    assert json.loads(report.read_text(encoding="utf-8"))["verdict"] == "pass"
    missing = str(tmp_path / "nowhere")
    assert main(["replay", missing, "--mapping", str(pose), "--json", str(report)]) == 2
    assert not report.exists()
    assert main(["replay", str(bag), "--mapping", str(pose), "--json", str(report)]) == 0
    bad_dump = str(tmp_path / "no_dir" / "dump.jsonl")
    args = ["replay", str(bag), "--mapping", str(pose), "--json", str(report), "--dump", bad_dump]
    assert main(args) == 2
    assert not report.exists()
    capsys.readouterr()
