"""Text and variable fields: strings as vocabulary indices or hashes, sequence lengths, fixed
slices of variable arrays; ``where`` with ``[*]`` (any element) and typed values."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
from replay_bags import T, write_bag

from marlspec.cli import main
from marlspec.replay import ReplayError, RosbagReplayEnv, replay_bag

WORDS = ["moving", "idle", "docked", "moving", "idle", "moving"]
LENGTHS = [5, 3, 7, 4, 6, 5]
SEC = 1_000_000_000


def _stamp(k: int):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=k, nanosec=0), frame_id="laser"
    )


def scan(k: int, n: int):
    return T["sensor_msgs/msg/LaserScan"](
        header=_stamp(k),
        angle_min=0.0,
        angle_max=1.0,
        angle_increment=0.1,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.0,
        range_max=10.0,
        ranges=np.arange(n, dtype=np.float32) + k,
        intensities=np.zeros(0, dtype=np.float32),
    )


def tf(k: int, frames: list[str]):
    transforms = [
        T["geometry_msgs/msg/TransformStamped"](
            header=_stamp(k),
            child_frame_id=frame,
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(k), y=0.0, z=0.0),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        )
        for frame in frames
    ]
    return T["tf2_msgs/msg/TFMessage"](transforms=transforms)


def text_bag(tmp: Path, storage: str = "mcap") -> Path:
    messages = []
    for k, (word, n) in enumerate(zip(WORDS, LENGTHS, strict=True)):
        t = (k + 1) * SEC
        messages.append(
            ("/status", "std_msgs/msg/String", t - 10, T["std_msgs/msg/String"](data=word))
        )
        # the robot's frame is the second transform on even steps, absent on step 3
        frames = ["map"] if k == 3 else (["map", "base_link"] if k % 2 == 0 else ["base_link"])
        messages.append(("/tf", "tf2_msgs/msg/TFMessage", t - 5, tf(k, frames)))
        messages.append(("/scan", "sensor_msgs/msg/LaserScan", t, scan(k, n)))
    return write_bag(tmp / f"text_{storage}", messages, storage=storage)


MAPPING = """
version = 1
[step]
rule = "driver"
topic = "/scan"

[[agents.robot.observation]]
topic = "/scan"
fields = [{ length = "ranges" }, { slice = "ranges", start = 1, stop = 3 }]

[[agents.robot.observation]]
topic = "/status"
fields = [{ vocabulary = "data" }, { hash = "data", buckets = 8 }]
"""


def mapping(tmp: Path, text: str = MAPPING) -> Path:
    path = tmp / "mapping.toml"
    path.write_text(text, encoding="utf-8")
    return path


def observations(env: RosbagReplayEnv) -> list[list[float]]:
    obs, _ = env.reset(seed=0)
    out = [obs["robot"].tolist()]
    while True:
        nxt, _, terms, truncs, _ = env.step(env.logged_actions())
        out.append(nxt["robot"].tolist())
        if terms["robot"] or truncs["robot"]:
            return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_strings_lengths_and_slices_replay_as_numbers(tmp_path, storage):
    env = RosbagReplayEnv(text_bag(tmp_path, storage), mapping(tmp_path))
    vocabulary = {w: i for i, w in enumerate(sorted(set(WORDS)))}
    expected = [
        [float(n), 1.0 + k, 2.0 + k, float(vocabulary[w]), float(zlib.crc32(w.encode()) % 8)]
        for k, (w, n) in enumerate(zip(WORDS, LENGTHS, strict=True))
    ]
    assert observations(env) == expected


def test_a_slice_past_a_short_sequence_is_no_value(tmp_path):
    text = MAPPING.replace("stop = 3", "stop = 5")  # steps 1 and 3 hold 3 and 4 ranges
    env = RosbagReplayEnv(text_bag(tmp_path), mapping(tmp_path, text))
    rows = observations(env)
    assert [r[0] for r in rows] == [5.0, 5.0, 7.0, 7.0, 6.0, 5.0]  # the value before stands


def test_a_string_field_still_needs_an_encoding(tmp_path):
    text = MAPPING.replace('{ vocabulary = "data" }, { hash = "data", buckets = 8 }', '"data"')
    result = replay_bag(text_bag(tmp_path), mapping(tmp_path, text))
    assert [f.clause for f in result.findings] == ["BAG-2"]


@pytest.mark.parametrize(
    "bad",
    [
        '{ length = "header.stamp.sec" }',  # a number has no length
        '{ vocabulary = "ranges" }',  # not a string
        '{ slice = "header.frame_id", start = 0, stop = 2 }',  # not an array of numbers
        '"ranges"',  # a sequence, not indexed
    ],
)
def test_encodings_of_the_wrong_kind_of_field_are_bag_2(tmp_path, bad):
    text = MAPPING.replace('{ length = "ranges" }', bad)
    result = replay_bag(text_bag(tmp_path), mapping(tmp_path, text))
    assert [f.clause for f in result.findings] == ["BAG-2"]


@pytest.mark.parametrize(
    "bad",
    [
        '{ length = "ranges", vocabulary = "x" }',
        '{ hash = "data" }',
        '{ slice = "ranges", start = 2, stop = 2 }',
        '{ width = "ranges" }',
        '"ranges[*]"',  # any element: where conditions only
    ],
)
def test_malformed_field_tables_are_mapping_errors(tmp_path, bad, capsys):
    text = MAPPING.replace('{ length = "ranges" }', bad)
    code = main(["replay", str(text_bag(tmp_path)), "--mapping", str(mapping(tmp_path, text))])
    assert code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


TF_MAPPING = """
version = 1
[step]
rule = "driver"
topic = "/scan"

[[agents.robot.observation]]
topic = "/scan"
fields = [{ length = "ranges" }]

[[agents.robot.observation]]
topic = "/tf"
fields = ["transforms[0].transform.translation.x"]
where = { "transforms[*].child_frame_id" = "base_link" }
"""


def test_where_any_element_matches_a_frame_in_any_position(tmp_path):
    env = RosbagReplayEnv(text_bag(tmp_path), mapping(tmp_path, TF_MAPPING))
    # /tf messages with base_link anywhere: steps 0, 1, 2, 4, 5 (step 3 has only map)
    assert [r[1] for r in observations(env)] == [0.0, 1.0, 2.0, 2.0, 4.0, 5.0]


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('"base_link"', "3"),  # a number for a string field
        ('"transforms[*].child_frame_id" = "base_link"', '"transforms[0].header.stamp.sec" = "3"'),
        ('"transforms[*].child_frame_id" = "base_link"', '"transforms[0].header.stamp.sec" = 1.5'),
        ('"transforms[*].child_frame_id" = "base_link"', '"transforms[0].header.stamp.sec" = true'),
    ],
)
def test_a_where_value_of_the_wrong_type_is_a_mapping_error_with_its_line(
    tmp_path, capsys, old, new
):
    text = TF_MAPPING.replace(old, new)
    line = next(n for n, t in enumerate(text.splitlines(), 1) if t.startswith("where"))
    path = mapping(tmp_path, text)
    with pytest.raises(ReplayError, match=f"line {line}"):
        RosbagReplayEnv(text_bag(tmp_path), path)
    assert main(["replay", str(text_bag(tmp_path / "again")), "--mapping", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert f"line {line}" in err[0]


def test_a_string_bag_replays_through_the_cli(tmp_path):
    result = replay_bag(text_bag(tmp_path), mapping(tmp_path))
    assert result.findings == ()
    assert result.transitions == len(WORDS) - 1


def test_bag_mapping_suggests_an_encoding_for_a_string_topic(tmp_path, capsys):
    assert main(["bag", "mapping", str(text_bag(tmp_path))]) == 0
    out = capsys.readouterr().out
    status = next(line for line in out.splitlines() if line.startswith("# /status"))
    assert '{ vocabulary = "data" }' in status
