"""Several topics per robot on real ROS 2 (rclpy over FastDDS, the built-in sim with laser
scans, each test in its own domain), and the board's per-stream reset rules (no graph)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from marlspec.errors import ContractViolation
from marlspec.ros import (
    ConnectorConfig,
    JoinConfig,
    JoinedTopic,
    Ros2ParallelEnv,
    RosGraphError,
    SimConfig,
    load_config,
)
from marlspec.ros.board import CommitBoard
from marlspec.ros.config import SCAN_BEAMS
from marlspec.ros.joined import RobotJoins, parse_field
from marlspec.ros.task import Sample
from marlspec.ros.testing import leaked_threads, running_sim

pytestmark = pytest.mark.timeout(180)

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "ros"
SCANNING = SimConfig(robots=2, rate=20, scan_rate=10, scan_latency=0.01)


def test_a_two_topic_config_attaches_and_steps_with_both_topics_fields(domain):
    config = load_config(EXAMPLES / "two_topics.toml").replace(domain_id=domain)
    assert len(config.joined_topics) == 1
    with running_sim(SCANNING, domain), Ros2ParallelEnv(config) as env:
        observations, _ = env.reset(seed=0)
        base = 8 + 2 * (len(config.robots) - 1)
        assert env.observation_space("robot_0").shape == (base + SCAN_BEAMS,)
        for _ in range(6):
            observations, *_ = env.step(dict.fromkeys(env.agents, 1))
            milestone = env.marlspec_extras()[0]
            assert min(milestone.observed.values()) >= milestone.target
        for agent, observation in observations.items():
            assert env.observation_space(agent).contains(observation)
            scan = observation[base:]
            # ranges to the walls of a 3 m arena, over its diagonal: inside (0, 1]
            assert np.all(scan > 0), scan
            assert np.all(scan <= 1), scan
    assert leaked_threads("marlspec-ros") == []


def test_the_gazebo_style_sim_joins_its_scans_across_resets_that_restart_sim_time(domain):
    sim = SimConfig(robots=2, rate=20, style="gazebo", scan_rate=10)
    config = sim.connector(domain_id=domain)
    with running_sim(sim, domain), Ros2ParallelEnv(config) as env:
        for seed in range(3):
            env.reset(seed=seed)
            assert max(env.marlspec_extras()[0].observed.values()) <= 4
            for _ in range(3):
                env.step(dict.fromkeys(env.agents, 1))
                milestone = env.marlspec_extras()[0]
                assert min(milestone.observed.values()) >= milestone.target


def test_a_joined_topic_nobody_publishes_fails_the_build_with_ros_4(domain):
    sim = SimConfig(robots=2, rate=20)  # no scans
    config = sim.connector(
        domain_id=domain, joined_topics=(SCANNING.scan_topic(),), connect_timeout=2.0
    )
    with running_sim(sim, domain), pytest.raises(RosGraphError) as caught:
        Ros2ParallelEnv(config)
    assert {(f.clause, f.agent) for f in caught.value.findings} == {
        ("ROS-4", "robot_0"),
        ("ROS-4", "robot_1"),
    }
    assert "/robot_0/scan" in caught.value.findings[0].message


# -- configuration ---------------------------------------------------------------------------


def test_joined_topics_and_the_join_read_from_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        '[[joined_topics]]\ntopic = "/{robot}/scan"\ntype = "sensor_msgs/msg/LaserScan"\n'
        'fields = ["ranges[0:2]", "range_max"]\nscale = 4.0\n'
        'qos = { reliability = "best_effort" }\n[join]\nslop = 0.02\nqueue_size = 4\n'
    )
    config = load_config(path)
    (topic,) = config.joined_topics
    assert topic.size == 3
    assert topic.qos is not None
    assert topic.qos.reliability == "best_effort"
    assert config.join == JoinConfig(0.02, 4)


@pytest.mark.parametrize(
    "bad",
    [
        {"fields": ()},
        {"fields": ("ranges[3:1]",)},
        {"fields": ("ranges[",)},
        {"scale": 0.0},
    ],
)
def test_bad_joined_topics_are_refused(bad):
    values = {"topic": "/{robot}/scan", "type": "sensor_msgs/msg/LaserScan", "fields": ("x",)}
    with pytest.raises(ValueError, match=r"fields|slice|scale|attribute path"):
        JoinedTopic(**{**values, **bad})


def test_joined_topics_need_a_stamp_or_clock_commit_source():
    with pytest.raises(ValueError, match="joined_topics"):
        ConnectorConfig(
            joined_topics=(SCANNING.scan_topic(),), commit_source="field", commit_field="a"
        )
    assert parse_field("ranges[2]").size == 1


# -- the board's streams (no graph) ----------------------------------------------------------


class _Stamp:
    def __init__(self, ns: int) -> None:
        self.sec, self.nanosec = divmod(ns, 1_000_000_000)


class _Header:
    def __init__(self, ns: int) -> None:
        self.stamp = _Stamp(ns)


class _Scan:
    def __init__(self, ns: int, ranges: list[float]) -> None:
        self.header = _Header(ns)
        self.ranges = ranges


MS = 1_000_000


def _joins(board: CommitBoard) -> RobotJoins:
    config = ConnectorConfig(
        robots=board.agents,
        joined_topics=(JoinedTopic("/{robot}/scan", "x/msg/Y", ("ranges[0:1]",)),),
        commit_period=0.05,
        join=JoinConfig(slop=0.0),
    )
    return RobotJoins(config, board, lambda sec, ns: (sec * 1_000_000_000 + ns) // (50 * MS))


def _odom(joins: RobotJoins, robot: str, commit: int) -> None:
    joins.offer_primary(robot, Sample(commit, 0.0, 0.0, 0.0, 0.0, 0.0), _Scan(commit * 50 * MS, []))


def test_a_late_pre_reset_scan_never_joins_a_post_reset_odometry():
    board = CommitBoard(("r",))
    joins = _joins(board)
    for commit in (70, 71):
        _odom(joins, "r", commit)
        joins.offer_joined("r", 0, _Scan(commit * 50 * MS, [float(commit)]))
    assert board.latest()["r"].extras == (71.0,)
    board.epoch_restart()  # sim time restarts at 0
    _odom(joins, "r", 0)
    joins.offer_joined("r", 0, _Scan(72 * 50 * MS, [72.0]))  # in flight from before the reset
    assert board.wait(("r",), 0.05) is None  # odometry 0 has no scan yet
    joins.offer_joined("r", 0, _Scan(0, [0.5]))
    got = board.wait(("r",), 0.5)
    assert got is not None
    assert (got["r"].commit, got["r"].extras) == (0, (0.5,))
    assert board.stats.before_reset == 1


def test_a_joined_stream_whose_commits_go_back_is_ros_2():
    board = CommitBoard(("r",))
    joins = _joins(board)
    board.epoch(None)
    joins.offer_joined("r", 0, _Scan(5 * 50 * MS, [1.0]))
    joins.offer_joined("r", 0, _Scan(3 * 50 * MS, [1.0]))
    with pytest.raises(ContractViolation) as caught:
        board.wait(("r",), 0.5)
    assert caught.value.clause == "ROS-2"


def test_the_commit_of_a_joined_set_is_its_oldest_message_s():
    board = CommitBoard(("r",))
    config = ConnectorConfig(
        robots=("r",),
        joined_topics=(JoinedTopic("/{robot}/scan", "x/msg/Y", ("ranges[0:1]",)),),
        join=JoinConfig(slop=0.1),
    )
    joins = RobotJoins(config, board, lambda sec, ns: (sec * 1_000_000_000 + ns) // (50 * MS))
    board.epoch(None)
    _odom(joins, "r", 4)
    joins.offer_joined("r", 0, _Scan(3 * 50 * MS, [1.0]))  # 50 ms older, within the slop
    joins.offer_joined("r", 0, _Scan(5 * 50 * MS, [2.0]))  # past the odometry: decides it
    assert board.latest()["r"].commit == 3


def test_a_reply_reset_drops_each_topic_s_messages_below_its_commit():
    board = CommitBoard(("r",))
    joins = _joins(board)
    board.epoch(10)  # the reset answered commit=10
    joins.offer_joined("r", 0, _Scan(9 * 50 * MS, [9.0]))  # a scan from before it, late
    _odom(joins, "r", 10)
    assert board.wait(("r",), 0.05) is None  # the pre-reset scan is not joined to it
    joins.offer_joined("r", 0, _Scan(10 * 50 * MS, [10.0]))
    got = board.wait(("r",), 0.5)
    assert got is not None
    assert (got["r"].commit, got["r"].extras) == (10, (10.0,))
    assert board.stats.before_reset == 1


def test_the_sim_s_scan_ranges_reach_the_walls():
    import math

    from marlspec.ros.scan import to_wall

    assert to_wall(0.0, 0.0, 0.0, 1.5) == pytest.approx(1.5)
    assert to_wall(1.0, 0.0, math.pi, 1.5) == pytest.approx(2.5)
    assert to_wall(0.0, 0.0, math.pi / 4, 1.5) == pytest.approx(1.5 * math.sqrt(2))


def test_the_fault_relay_carries_the_joined_topics_too(domain):
    from marlspec.ros import start_relay

    config = load_config(EXAMPLES / "two_topics.toml").replace(domain_id=domain)
    with running_sim(SCANNING, domain):
        relay, relayed = start_relay(config, domain_id=domain)
        assert [j.topic for j in relayed.joined_topics] == ["/relay/{robot}/scan"]
        base = 8 + 2 * (len(config.robots) - 1)
        with Ros2ParallelEnv(relayed, sim=relay) as env:  # the env owns the relay
            env.reset(seed=0)
            for _ in range(4):
                observations, *_ = env.step(dict.fromkeys(env.agents, 1))
            for observation in observations.values():
                assert np.all(observation[base:] > 0)  # scans came through the relay
