"""Replay order (BAG-9): log time, then header stamp where the type has one, then topic, bytes.

The property writes real rosbag2 bags (both storages) with random interleavings of stamped and
unstamped topics, many ties in log time, and compares what replay reads with a plain definition
computed from rosbags' own deserializer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from replay_bags import write_bag
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from marlspec.replay import RosbagReplayEnv, replay_bag
from marlspec.replay.bagopen import open_bag

STORE = get_typestore(Stores.ROS2_JAZZY)
STORE.register(get_types_from_msg("float64 x\nstd_msgs/Header header", "test_msgs/msg/LateHeader"))
T = STORE.types

TOPICS = {
    "/odom": "geometry_msgs/msg/PoseStamped",  # header first: read from the bytes
    "/twist": "geometry_msgs/msg/TwistStamped",
    "/late": "test_msgs/msg/LateHeader",  # header not first: read through the deserializer
    "/cmd_vel": "geometry_msgs/msg/Twist",  # no header: the stamp is the log time
}


def stamp(ns: int) -> Any:
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def header(ns: int) -> Any:
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id="odom")


def vec(x: float) -> Any:
    return T["geometry_msgs/msg/Vector3"](x=x, y=0.0, z=0.0)


def message(topic: str, stamp_ns: int, x: float) -> Any:
    if topic == "/odom":
        point = T["geometry_msgs/msg/Point"](x=x, y=0.0, z=0.0)
        quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        pose = T["geometry_msgs/msg/Pose"](position=point, orientation=quat)
        return T["geometry_msgs/msg/PoseStamped"](header=header(stamp_ns), pose=pose)
    twist = T["geometry_msgs/msg/Twist"](linear=vec(x), angular=vec(0.0))
    if topic == "/twist":
        return T["geometry_msgs/msg/TwistStamped"](header=header(stamp_ns), twist=twist)
    if topic == "/late":
        return T["test_msgs/msg/LateHeader"](x=x, header=header(stamp_ns))
    return twist


def plain_order(path: Path) -> list[tuple[int, str, bytes]]:
    """The definition: sorted by (log time, header stamp if any else log time, topic, bytes)."""
    with Reader(path) as reader:
        raw = [(t, c.topic, bytes(d), c.msgtype) for c, t, d in reader.messages()]

    def key(item: tuple[int, str, bytes, str]) -> tuple[int, int, str, bytes]:
        t, topic, data, msgtype = item
        decoded = STORE.deserialize_cdr(data, msgtype)
        h = getattr(decoded, "header", None)
        s = t if h is None else h.stamp.sec * 10**9 + h.stamp.nanosec
        return (t, s, topic, data)

    return [(t, topic, data) for t, topic, data, _ in sorted(raw, key=key)]


BASE = 1_700_000_000 * 10**9

messages_strategy = st.lists(
    st.tuples(
        st.sampled_from(sorted(TOPICS)),
        st.integers(0, 3),  # log time: few values, so ties are the rule
        st.integers(-3, 6),  # stamp relative to the log time, in ms
        st.integers(0, 2),  # payload: equal stamps and payloads on one topic happen too
    ),
    min_size=1,
    max_size=14,
)


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(messages_strategy, st.sampled_from(["mcap", "sqlite3"]), st.randoms(use_true_random=False))
def test_replay_order_is_the_plain_definition_for_any_interleaving(
    tmp_path_factory, drawn, storage, rnd
):
    rows = [
        (topic, TOPICS[topic], BASE + t * 10**6, message(topic, BASE + t * 10**6 + ds * 10**6, x))
        for topic, t, ds, x in drawn
    ]
    rnd.shuffle(rows)  # any write order
    path = write_bag(
        tmp_path_factory.mktemp("order") / "bag", rows, storage=storage, typestore=STORE
    )
    with open_bag(path) as bag:
        got = bag.read(sorted(TOPICS))
    assert got == plain_order(path)


def test_a_bag_without_ties_is_in_log_time_order_and_no_stamp_decides(tmp_path):
    """Stamps that disagree with log time do not reorder messages logged at different times."""
    rows = [
        ("/odom", TOPICS["/odom"], BASE + i * 10**6, message("/odom", BASE - i * 10**6, float(i)))
        for i in (3, 0, 2, 1)
    ]
    path = write_bag(tmp_path / "bag", rows, storage="sqlite3", typestore=STORE)
    with open_bag(path) as bag:
        got = bag.read(["/odom"])
    assert [t for t, _, _ in got] == [BASE + i * 10**6 for i in range(4)]


ODOM_MAPPING = """
[step]
rule = "driver"
topic = "/odom"

[agents.robot]
reward = { function = "observation_delta_norm", components = [1] }

[[agents.robot.observation]]
topic = "/odom"
fields = ["header.stamp.nanosec", "pose.position.x"]
"""


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_burst_logged_at_one_instant_replays_in_stamp_order(tmp_path, storage):
    """The issue's case: four /odom messages logged at once, written out of stamp order."""
    stamps_ms = [971_712, 971_604, 971_640, 971_676]  # as a real recorder wrote them
    rows = [("/odom", TOPICS["/odom"], 971_500 * 10**6, message("/odom", 0, 0.0))]
    rows += [
        ("/odom", TOPICS["/odom"], 971_720 * 10**6, message("/odom", s * 10**6, s / 1000.0))
        for s in stamps_ms
    ]
    path = write_bag(tmp_path / "bag", rows, storage=storage, typestore=STORE)
    mapping = tmp_path / "m.toml"
    mapping.write_text(ODOM_MAPPING, encoding="utf-8")
    env = RosbagReplayEnv(path, mapping)
    env.reset(seed=0)
    xs, travelled = [], 0.0
    for _ in range(4):
        observations, rewards, *_ = env.step({"robot": 0})
        xs.append(float(observations["robot"][1]))
        travelled += rewards["robot"]
    assert xs == [s / 1000.0 for s in sorted(stamps_ms)]
    # the distance reward is the distance travelled, not inflated by a jump ahead and back
    assert travelled == pytest.approx(xs[-1])
    result = replay_bag(path, mapping)
    assert result.findings == ()
    assert result.transitions == 4
