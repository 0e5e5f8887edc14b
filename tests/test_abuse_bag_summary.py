"""An mcap summary that lies about its data section, and one type defined twice, differently: a
red team's bags that replayed with exit 0 and no finding. rosbags finds an mcap file's messages
through its summary (chunk indexes, channels, schemas), so a summary that disagrees with the data
section (or fails its CRC) is BAG-1; two definitions of one type are BAG-3. The honest bag next
to each lie passes. The bags and the lies are tests/replay_mcap.py's."""

from __future__ import annotations

import json
import shutil
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from replay_bags import POSE_MAPPING, clauses, driver_text, mapping_file
from replay_mcap import (
    FLOAT64,
    Mcap,
    alter_the_summary,
    chunked_poses,
    copy_an_index_over_the_next,
    count_no_poses,
    drop_an_index,
    list_a_chunk_twice,
    move_an_end_time_back,
    redefine_poses,
    rewrite_summary,
    two_definitions,
)

from marlspec.cli import main
from marlspec.replay import replay_bag

LIES: dict[str, Callable[[Mcap], None]] = {
    "a chunk index replaced by a copy of another": copy_an_index_over_the_next,
    "a chunk index dropped, the statistics adjusted": drop_an_index,
    "an end time moved back, the statistics adjusted": move_an_end_time_back,
    "a chunk listed twice, the statistics adjusted": list_a_chunk_twice,
    "a channel counted on no message of a chunk": count_no_poses,
}


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The honest mcap file: four chunks of /p's poses, each beside its /blob."""
    return chunked_poses(tmp_path_factory.mktemp("written") / "bag.mcap")


@pytest.fixture
def file(written: Path, tmp_path: Path) -> Path:
    """A copy of the honest mcap file, replayed on its own (no metadata.yaml: only the summary
    says what the file holds)."""
    return Path(shutil.copy(written, tmp_path / "bag.mcap"))


def test_the_written_bag_has_four_chunks_of_poses(file):
    mcap = Mcap.read(file)
    assert len(mcap.indexes()) == 4
    assert all(any(c == 1 for c, _ in mcap.messages(n)) for n in range(4))


@pytest.mark.parametrize("crcs", [False, True], ids=["no CRCs", "every CRC"])
def test_the_honest_summary_passes_replay_and_bag_info(file, tmp_path, capsys, crcs):
    rewrite_summary(file, None, crcs=crcs)
    pose = mapping_file(tmp_path, POSE_MAPPING)
    result = replay_bag(file, pose)
    assert clauses(result) == []
    assert result.transitions == 39
    assert main(["replay", str(file), "--mapping", str(pose)]) == 0
    assert main(["bag", "info", str(file), "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []


@pytest.mark.parametrize("crcs", [False, True], ids=["no CRCs", "every CRC"])
@pytest.mark.parametrize("lie", list(LIES))
def test_a_summary_that_lies_about_the_chunks_is_bag1(file, tmp_path, capsys, lie, crcs):
    rewrite_summary(file, LIES[lie], crcs=crcs)
    pose = mapping_file(tmp_path, POSE_MAPPING)
    result = replay_bag(file, pose)
    assert clauses(result) == ["BAG-1"]
    assert file.name in result.findings[0].message
    assert main(["replay", str(file), "--mapping", str(pose)]) == 1
    assert main(["bag", "info", str(file)]) == 1
    assert "BAG-1" in capsys.readouterr().err


def test_a_chunk_listed_twice_is_named_by_its_offset(file, tmp_path):
    mcap = rewrite_summary(file, list_a_chunk_twice, crcs=False)
    (offset,) = struct.unpack_from("<Q", mcap.index(0), 16)
    result = replay_bag(file, mapping_file(tmp_path, POSE_MAPPING))
    assert clauses(result) == ["BAG-1"]
    assert f"byte {offset}" in result.findings[0].message


def test_a_summary_that_fails_its_crc_is_bag1_though_rosbags_reads_it_right(file, tmp_path):
    alter_the_summary(file)
    pose = mapping_file(tmp_path, POSE_MAPPING)
    assert clauses(replay_bag(file, pose)) == ["BAG-1"]
    assert main(["replay", str(file), "--mapping", str(pose)]) == 1
    assert main(["bag", "info", str(file)]) == 1


@pytest.mark.parametrize("crcs", [False, True], ids=["no CRCs", "every CRC"])
def test_a_channel_the_summary_redefines_is_bag1(file, tmp_path, capsys, crcs):
    rewrite_summary(file, redefine_poses, crcs=crcs)
    q = mapping_file(tmp_path, driver_text("/q", "x", "y"))
    result = replay_bag(file, q)
    assert clauses(result) == ["BAG-1"]
    assert main(["replay", str(file), "--mapping", str(q)]) == 1
    assert main(["bag", "info", str(file)]) == 1
    assert "BAG-1" in capsys.readouterr().err


# -- one type, two definitions --------------------------------------------------------------------


def test_one_type_defined_twice_differently_is_bag3_in_replay_and_bag_info(tmp_path, capsys):
    file = two_definitions(tmp_path / "twice", "float32 data\nfloat32 extra\n")
    x = mapping_file(tmp_path, driver_text("/x", "data"))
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
    x = mapping_file(tmp_path, driver_text("/x", "data"))
    result = replay_bag(file, x)
    assert clauses(result) == []
    assert result.transitions == 39
    assert main(["replay", str(file), "--mapping", str(x)]) == 0
    capsys.readouterr()
    assert main(["bag", "info", str(file), "--json", "-"]) == 0
    assert json.loads(capsys.readouterr().out)["warnings"] == []
