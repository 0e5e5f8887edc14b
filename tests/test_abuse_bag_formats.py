"""A topic whose connections declare a serialization format other than CDR (rosbag2 keeps
such a bag, ``wrong_rmw_test``, to check that ``ros2 bag play`` refuses it) is BAG-1: as a single
file, or a directory without metadata.yaml, it was decoded as CDR and certified (a red team's
PASS of rosbag2's own bag, and of ROS 1 bytes labelled ``ros1`` with values like 1.3e-309). As a
bag directory rosbags refuses it from metadata.yaml (BAG-1 too). The same bag declared CDR
passes."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
from replay_bags import clauses, driver_text, mapping_file, x_bag

from marlspec.replay import replay_bag
from marlspec.replay.baginfo import bag_summary, starting_mapping
from marlspec.replay.bagopen import open_bag

X_MAPPING = driver_text("/x", "data")


def warnings_of(path: Path) -> tuple[str, ...]:
    with open_bag(path) as bag:
        return bag_summary(bag).warnings


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_topic_declared_wrong_format_is_bag_1_as_a_single_file(tmp_path, storage):
    file = x_bag(tmp_path / "bag", storage, "wrong_format")
    mapping = mapping_file(tmp_path, X_MAPPING)
    assert clauses(replay_bag(file, mapping)) == ["BAG-1"]
    assert any("'wrong_format'" in w and "BAG-1" in w for w in warnings_of(file))
    (tmp_path / "bag" / "metadata.yaml").unlink()  # the directory read file by file
    assert clauses(replay_bag(tmp_path / "bag", mapping)) == ["BAG-1"]


def test_a_sqlite3_topic_of_ros1_bytes_labelled_ros1_is_bag_1(tmp_path):
    file = x_bag(tmp_path / "bag", "sqlite3")
    with sqlite3.connect(file) as db:
        db.execute("UPDATE topics SET serialization_format='ros1'")
    assert clauses(replay_bag(file, mapping_file(tmp_path, X_MAPPING))) == ["BAG-1"]


def test_the_same_bag_declared_cdr_passes(tmp_path):
    file = x_bag(tmp_path / "bag", "sqlite3")
    result = replay_bag(file, mapping_file(tmp_path, X_MAPPING))
    assert (clauses(result), result.transitions) == ([], 19)
    assert warnings_of(file) == ()


def test_bag_mapping_offers_no_field_of_a_topic_that_is_not_cdr(tmp_path):
    file = x_bag(tmp_path / "bag", "mcap", "wrong_format")
    with open_bag(file) as bag:
        summary = bag_summary(bag)
    assert summary.topics[0].fields == ()
    with pytest.raises(ValueError, match="no topic"):
        starting_mapping(summary)
