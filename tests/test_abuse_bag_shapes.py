"""mcap files of shapes rosbag2 and the MCAP specification allow (a red team's conformance
shapes): an unindexed file, one logged out of order, one without message indexes,
one whose summary does not repeat its channels or schemas, one with a protobuf channel beside
the ROS 2 one, and one logged at 2**63 - 1 ns replay what their data sections hold (they were
BAG-1 blaming tampering, a KeyError, 0 messages or a lost message). The mcap files are
tests/replay_mcap.py's (``shaped_mcap``)."""

from __future__ import annotations

import pytest
from replay_bags import X_TIMES, clauses, driver_text, mapping_file, x_bag
from replay_mcap import Shape, shaped_mcap

from marlspec.replay import replay_bag
from marlspec.replay.baginfo import bag_summary
from marlspec.replay.bagopen import open_bag
from marlspec.replay.errors import ReplayError

TIMES = X_TIMES
X_MAPPING = driver_text("/x", "data")


@pytest.fixture(scope="module")
def honest(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The digest of /x replayed from a bag rosbags writes (every index, in order)."""
    tmp = tmp_path_factory.mktemp("honest")
    result = replay_bag(x_bag(tmp / "bag", "mcap"), mapping_file(tmp, X_MAPPING))
    assert clauses(result) == []
    assert result.transitions == 19
    return result.digest


# -- mcap shapes rosbags misreads through the summary ---------------------------------------------

SHAPES = {
    "unindexed (fastwrite: no chunk, no summary)": Shape(chunk=None, summary=False),
    "chunked, no summary": Shape(summary=False),
    "a summary without chunk indexes": Shape(chunk_indexes=False),
    "no message index (noMessageIndex)": Shape(message_indexes=False),
    "channels not repeated (noRepeatedChannels)": Shape(repeat_channels=False),
    "schemas not repeated (noRepeatedSchemas)": Shape(repeat_schemas=False),
    "neither repeated": Shape(repeat_channels=False, repeat_schemas=False),
    "schemas not repeated, no statistics": Shape(repeat_schemas=False, statistics=False),
}


@pytest.mark.parametrize("name", list(SHAPES))
def test_a_shape_rosbag2_writes_replays_every_message(tmp_path, honest, name):
    file = shaped_mcap(tmp_path / "bag.mcap", TIMES, SHAPES[name])
    result = replay_bag(file, mapping_file(tmp_path, X_MAPPING))
    assert (clauses(result), result.transitions, result.digest) == ([], 19, honest)
    with open_bag(file) as bag:
        summary = bag_summary(bag)
    assert (summary.messages, summary.warnings) == (20, ())


@pytest.mark.parametrize("chunk", [None, 7], ids=["unchunked", "chunked"])
def test_messages_logged_out_of_order_in_an_unindexed_file_replay_in_log_time_order(
    tmp_path, chunk
):
    times = list(TIMES)
    times[3], times[4] = times[4], times[3]
    file = shaped_mcap(tmp_path / "bag.mcap", times, Shape(chunk=chunk, summary=False))
    sorted_file = shaped_mcap(tmp_path / "sorted.mcap", TIMES, Shape(chunk=chunk, summary=False))
    mapping = mapping_file(tmp_path, X_MAPPING)
    result = replay_bag(file, mapping)
    assert (clauses(result), result.transitions) == ([], 19)
    assert result.digest != replay_bag(sorted_file, mapping).digest  # values 3 and 4 swapped
    with open_bag(file) as bag:
        assert bag_summary(bag).messages == 20


def test_a_message_logged_at_the_last_int64_ns_is_read(tmp_path):
    times = [*TIMES[:19], 2**63 - 1]
    for shape in (Shape(chunk=None, summary=False), Shape()):
        file = shaped_mcap(tmp_path / "bag.mcap", times, shape)
        result = replay_bag(file, mapping_file(tmp_path, X_MAPPING))
        assert (clauses(result), result.transitions) == ([], 19)


@pytest.mark.parametrize("encoding", ["protobuf", "jsonschema", "ros1msg", "flatbuffer"])
@pytest.mark.parametrize("summary", [True, False], ids=["summary", "no summary"])
def test_a_foreign_schema_beside_the_ros2_topic_leaves_it_replayable(
    tmp_path, honest, encoding, summary
):
    file = shaped_mcap(tmp_path / "bag.mcap", TIMES, Shape(summary=summary, foreign=encoding))
    result = replay_bag(file, mapping_file(tmp_path, X_MAPPING))
    assert (clauses(result), result.digest) == ([], honest)
    foreign = driver_text("/foreign", "a")
    assert set(clauses(replay_bag(file, mapping_file(tmp_path, foreign, "f.toml")))) == {
        "BAG-1",  # json, not CDR
        "BAG-3",  # foo.Bar has no ROS definition
    }


def test_a_bag_directory_of_an_unindexed_file_compares_its_metadata_counts(tmp_path, honest):
    """Read by a scan of its data, a bag directory's file is still held to metadata.yaml."""
    file = x_bag(tmp_path / "bag", "mcap")
    mapping = mapping_file(tmp_path, X_MAPPING)
    shaped_mcap(file, TIMES, Shape(chunk=None, summary=False))
    result = replay_bag(tmp_path / "bag", mapping)
    assert (clauses(result), result.digest) == ([], honest)
    shaped_mcap(file, TIMES[:19], Shape(chunk=None, summary=False))
    assert clauses(replay_bag(tmp_path / "bag", mapping)) == ["BAG-1"]


def test_a_shape_read_by_its_data_section_still_fails_a_summary_crc(tmp_path):
    file = shaped_mcap(tmp_path / "bag.mcap", TIMES, Shape(message_indexes=False))
    raw = bytearray(file.read_bytes())
    raw[-8 - 4 : -8] = b"\x01\x02\x03\x04"  # the footer's summary CRC
    file.write_bytes(bytes(raw))
    assert clauses(replay_bag(file, mapping_file(tmp_path, X_MAPPING))) == ["BAG-1"]


def test_a_lone_mcap_file_of_another_profile_is_not_a_rosbag2_bag(tmp_path):
    file = shaped_mcap(tmp_path / "bag.mcap", TIMES, Shape(profile=""))
    with pytest.raises(ReplayError, match="profile"):
        open_bag(file)


@pytest.mark.parametrize("suffix", [".mcap", ".db3"])
def test_a_git_lfs_pointer_is_not_a_rosbag2_bag(tmp_path, suffix):
    """A repository's bag not fetched (foxglove/mcap's test data): exit 2 naming the remedy,
    not BAG-1 'File magic is invalid'."""
    file = tmp_path / f"bag{suffix}"
    file.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:00\nsize 1\n")
    with pytest.raises(ReplayError, match="git lfs pull"):
        open_bag(file)
