"""``marlspec bag info`` and ``marlspec bag mapping`` on real rosbag2 bags written here."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from replay_bags import JAZZY, T, write_bag, write_odometry

from marlspec.cli import main
from marlspec.replay import load_mapping, replay_bag

BASE = 1_700_000_000 * 10**9


def odometry_msg(i: int, t: int) -> Any:
    time = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
    header = T["std_msgs/msg/Header"](stamp=time, frame_id="odom")
    vec = T["geometry_msgs/msg/Vector3"]
    pose = T["geometry_msgs/msg/PoseWithCovariance"](
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=0.01 * i, y=0.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        ),
        covariance=np.zeros(36),
    )
    twist = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](
            linear=vec(x=0.2, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.1)
        ),
        covariance=np.zeros(36),
    )
    return T["nav_msgs/msg/Odometry"](
        header=header, child_frame_id="base_footprint", pose=pose, twist=twist
    )


def nav_bag(path: Path, storage: str) -> Path:
    """One second of a Nav2-style robot: /odom 20 Hz, /cmd_vel 10 Hz, /rosout-like text 2 Hz."""
    vec = T["geometry_msgs/msg/Vector3"]
    rows: list[tuple[str, str, int, Any]] = []
    for i in range(20):
        t = BASE + i * 50_000_000
        rows.append(("/odom", "nav_msgs/msg/Odometry", t, odometry_msg(i, t)))
        if i % 2 == 0:
            cmd = T["geometry_msgs/msg/Twist"](
                linear=vec(x=0.2, y=0, z=0), angular=vec(x=0, y=0, z=0)
            )
            rows.append(("/cmd_vel", "geometry_msgs/msg/Twist", t + 1_000_000, cmd))
        if i % 10 == 0:
            rows.append(
                (
                    "/chatter",
                    "std_msgs/msg/String",
                    t + 2_000_000,
                    T["std_msgs/msg/String"](data="hi"),
                )
            )
    return write_bag(path, rows, storage=storage)


def info_json(capsys: pytest.CaptureFixture[str], bag: Path) -> dict[str, Any]:
    assert main(["bag", "info", str(bag), "--json", "-"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_info_lists_topics_types_counts_rates_layout_and_qos(tmp_path, capsys, storage):
    bag = nav_bag(tmp_path / "nav", storage)
    info = info_json(capsys, bag)
    assert info["storage"] == storage
    assert info["messages"] == 20 + 10 + 2
    assert info["duration_s"] == pytest.approx(0.95)
    topics = {t["name"]: t for t in info["topics"]}
    assert sorted(topics) == ["/chatter", "/cmd_vel", "/odom"]
    odom, cmd, chatter = topics["/odom"], topics["/cmd_vel"], topics["/chatter"]
    assert (odom["type"], odom["count"], odom["read"]) == ("nav_msgs/msg/Odometry", 20, 20)
    assert odom["rate_hz"] == pytest.approx(20.0)
    assert cmd["rate_hz"] == pytest.approx(10.0)
    assert (odom["fixed_layout"], cmd["fixed_layout"], chatter["fixed_layout"]) == (
        False,
        True,
        False,
    )
    assert (odom["header"], cmd["header"], chatter["header"]) == (True, False, False)
    assert "pose.pose.position.x" in odom["numeric_fields"]
    assert "pose.covariance" in odom["numeric_fields"]
    assert chatter["numeric_fields"] == []
    assert all(isinstance(t["qos"], list) for t in info["topics"])
    assert info["warnings"] == []


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_info_gives_the_offered_qos_a_recorder_listed(tmp_path, capsys, storage):
    bag = tmp_path / "odom"
    write_odometry(bag, storage, seconds=1.0)  # the QoS `ros2 bag record` lists
    topics = {t["name"]: t for t in info_json(capsys, bag)["topics"]}
    qos = topics["/odom"]["qos"]
    assert qos
    assert {(q["reliability"], q["durability"]) for q in qos} == {("reliable", "volatile")}


def test_bag_info_prints_a_table_on_stdout(tmp_path, capsys):
    bag = nav_bag(tmp_path / "nav", "mcap")
    assert main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    for word in ("/odom", "/cmd_vel", "nav_msgs/msg/Odometry", "mcap"):
        assert word in out


def test_bag_info_shows_what_the_storage_holds_when_the_metadata_disagrees(tmp_path, capsys):
    bag = tmp_path / "odom"
    write_odometry(bag, "sqlite3", seconds=1.0)
    meta = bag / "metadata.yaml"
    text = meta.read_text(encoding="utf-8")
    meta.write_text(text.replace("reliability: 1", "reliability: 2", 1), encoding="utf-8")
    info = info_json(capsys, bag)
    odom = {t["name"]: t for t in info["topics"]}["/odom"]
    assert odom["read"] == odom["count"] > 0  # what the storage holds (BAG-10), not 0
    assert any("/odom" in w and "BAG-10" in w for w in info["warnings"])


def test_bag_info_of_a_path_that_is_not_a_bag_exits_2_with_one_line(tmp_path, capsys):
    assert main(["bag", "info", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1


def test_bag_info_of_a_truncated_mcap_is_bag_1(tmp_path, capsys):
    bag = nav_bag(tmp_path / "nav", "mcap")
    data = next(bag.glob("*.mcap"))
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    assert main(["bag", "info", str(bag)]) == 1
    assert "BAG-1" in capsys.readouterr().err


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_starting_mapping_loads_and_replays_as_written(tmp_path, capsys, storage):
    bag = nav_bag(tmp_path / "nav", storage)
    out = tmp_path / "mapping.toml"
    assert main(["bag", "mapping", str(bag), "-o", str(out)]) == 0
    capsys.readouterr()
    text = out.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    assert data["step"] == {"rule": "driver", "topic": "/odom"}  # highest rate with a header
    # every numeric field of every topic is listed (commented out but the one observed)
    for path in ("pose.pose.position.y", "twist.twist.angular.z", "linear.x", "angular.z"):
        assert f'# "{path}",' in text
    assert "/chatter" in text  # named, with no numeric field to map
    load_mapping(out)
    code = main(["replay", str(bag), "--mapping", str(out), "--json", "-"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["verdict"] == "pass"
    assert report["transitions"] == 19


def test_uncommented_fields_of_the_starting_mapping_replay(tmp_path, capsys):
    bag = nav_bag(tmp_path / "nav", "mcap")
    assert main(["bag", "mapping", str(bag)]) == 0
    text = capsys.readouterr().out
    # the user's edit: observe y too, and take the whole /cmd_vel block as the logged action
    text = text.replace('# "pose.pose.position.y",', '"pose.pose.position.y",')
    lines = []
    in_cmd = False
    for line in text.splitlines():
        lines.append(line.replace("# ", "", 1) if in_cmd else line)
        if line.startswith("# /cmd_vel"):
            in_cmd = True
        elif not line.strip():
            in_cmd = False
    out = tmp_path / "edited.toml"
    out.write_text("\n".join(lines), encoding="utf-8")
    mapping = load_mapping(out)
    result = replay_bag(bag, mapping)
    assert result.findings == ()
    assert result.transitions == 19
    from marlspec.replay import RosbagReplayEnv

    env = RosbagReplayEnv(bag, mapping)
    assert env.observation_space("robot").shape == (2,)
    assert env.action_space("robot").shape == (6,)  # linear and angular x, y, z


def test_a_bag_with_nothing_numeric_gives_no_mapping_and_exits_2(tmp_path, capsys):
    rows = [
        ("/chatter", "std_msgs/msg/String", BASE + i, T["std_msgs/msg/String"](data=str(i)))
        for i in range(3)
    ]
    bag = write_bag(tmp_path / "text", rows, storage="mcap", typestore=JAZZY)
    assert main(["bag", "mapping", str(bag)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_bag_info_on_a_topic_recorded_with_two_types_says_so_and_counts_both(
    tmp_path, capsys, storage
):
    # it counted the first type's messages only ("the metadata lists 10, the storage holds 20:
    # BAG-1") and looked up "a, b" as one type ("no definition of ...: BAG-3")
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    pose, text = "geometry_msgs/msg/Pose2D", "std_msgs/msg/String"
    with Writer(tmp_path / "bag", version=8, storage_plugin=plugin) as writer:
        first = writer.add_connection("/x", pose, typestore=JAZZY)
        second = writer.add_connection("/x", text, typestore=JAZZY)
        for i in range(10):
            writer.write(first, 1000 + 10 * i, JAZZY.serialize_cdr(T[pose](1.0, 0.0, 0.0), pose))
            writer.write(second, 1005 + 10 * i, JAZZY.serialize_cdr(T[text](data="a"), text))
    assert main(["bag", "info", str(tmp_path / "bag"), "--json", "-"]) == 0
    info = json.loads(capsys.readouterr().out)
    (topic,) = info["topics"]
    assert (topic["count"], topic["read"]) == (20, 20)
    assert info["warnings"] == [
        f"/x: recorded with several types ({pose}, {text}); a replay needs one type per topic "
        "(BAG-2 if replayed)"
    ]
