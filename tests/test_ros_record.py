"""A live ROS 2 run of the connector, recorded with its raw topics, replays to the same run.

Real rclpy over FastDDS against the built-in sim (a child process on a leased ROS domain); the
``BagRecorder`` is both the trainer's recording callback and the connector's raw sink. Two
replays of the one bag are compared with what the live run saw:

- the recorded StepData stream (``[recorded]`` mapping) has the live run's digest;
- the raw topics alone, replayed with :func:`marlspec.ros.replay_mapping` (the target rule),
  give every step's target commit, the commit and fields of each robot's observation, and each
  robot's command, exactly as the live env read and sent them.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marlspec import RandomAgent, Trainer
from marlspec.replay import (
    BagRecorder,
    BagStep,
    RosbagReplayEnv,
    StepDataDigest,
    replay_bag,
)
from marlspec.ros import (
    CommandFields,
    CommitMilestone,
    ConnectorConfig,
    Ros2ParallelEnv,
    SimConfig,
    TaskConfig,
    replay_mapping,
)
from marlspec.ros.kinematics import MAX_ANGULAR, MAX_LINEAR
from marlspec.ros.testing import isolated_domain, running_sim

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
LOCKSTEP = SimConfig(robots=3, rate=0)  # a commit as soon as every robot has its command
TIMED = SimConfig(robots=3, rate=40.0, latency=0.005, jitter=0.01, seed=3)
"""Commits on a 40 Hz clock whatever the agents do, odometry delayed 5 to 15 ms per message."""
EPISODES, MAX_STEPS = 2, 12


class _Keep:
    def __init__(self) -> None:
        self.steps: list = []

    def after_step(self, data) -> None:
        self.steps.append(data)


@pytest.fixture(
    scope="module",
    params=[("mcap", LOCKSTEP), ("sqlite3", TIMED)],
    ids=["mcap-lockstep", "sqlite3-timed-jitter"],
)
def live_run(request, tmp_path_factory):
    storage, sim = request.param
    path = tmp_path_factory.mktemp("live") / "run"
    with isolated_domain() as domain, running_sim(sim, domain):
        config = sim.connector(
            domain_id=domain, task=TaskConfig(arena_size=sim.arena_size, max_steps=MAX_STEPS)
        )
        recorder = BagRecorder(path, storage=storage, chunk_steps=8)
        keep, digest = _Keep(), StepDataDigest()
        with Trainer(
            lambda: Ros2ParallelEnv(config, raw_sink=recorder),
            RandomAgent(7),
            [recorder, keep, digest],
        ) as trainer:
            summary = trainer.run(EPISODES, seed=11)
    assert summary.ok, summary
    return path, config, recorder, keep.steps, digest.hexdigest


def test_the_bag_holds_the_raw_topics_as_ros2_bag_record_would(live_run):
    path, config, recorder, steps, _ = live_run
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts: dict[str, int] = {}
        for connection in reader.connections:
            counts[connection.topic] = counts.get(connection.topic, 0) + connection.msgcount
    for robot in config.robots:
        assert types[f"/{robot}/odom"] == "nav_msgs/msg/Odometry"
        assert types[f"/{robot}/cmd_vel"] == "geometry_msgs/msg/TwistStamped"
        # every step sent one command per robot; every step and reset read one odometry or more
        assert counts[f"/{robot}/cmd_vel"] >= len(steps)
        assert counts[f"/{robot}/odom"] >= len(steps) + EPISODES
    assert recorder.steps == len(steps) == sum(1 for _ in steps)


def test_the_recorded_stream_replays_to_the_live_digest(live_run):
    path, _, _, steps, live_digest = live_run
    result = replay_bag(path)
    assert result.findings == ()
    assert result.transitions == len(steps)
    assert result.digest == live_digest


def _commit(row, period: float) -> int:
    return (int(row[0]) * 1_000_000_000 + int(row[1])) // round(period * 1e9)


def test_the_raw_topics_replay_to_the_same_commits_observations_and_commands(live_run, tmp_path):
    path, config, _, steps, _ = live_run
    mapping = tmp_path / "connector.toml"
    mapping.write_text(replay_mapping(config), encoding="utf-8")
    env = RosbagReplayEnv(path, mapping)
    assert env.findings == ()
    observed: dict[int, dict] = {}  # boundary commit -> every robot's raw observation
    commanded: dict[int, dict] = {}  # boundary commit -> every robot's logged command
    observations, _ = env.reset()
    first = env.marlspec_extras()[0].commit
    observed[first] = observations
    while env.agents:
        actions = dict(env.logged_actions())  # the logged joint action
        observations, *_ = env.step(actions)
        commit = env.marlspec_extras()[0].commit
        observed[commit], commanded[commit] = observations, dict(actions)
    half = config.task.arena_size / 2
    compared = 0
    for data in steps:
        milestone = data.extras[CommitMilestone]
        assert milestone.target in observed, f"no replayed step for target {milestone.target}"
        raw = observed[milestone.target]
        for robot in data.agents:
            row = raw[robot]
            # the robot's observation is the same message: its commit, then its fields
            assert _commit(row, config.commit_period) == milestone.observed[robot]
            x, y, qx, qy, qz, qw, v, w = row[2:]
            yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            live = data.next_observations[robot]
            expected = [x / half, y / half, math.cos(yaw), math.sin(yaw), v / MAX_LINEAR]
            expected.append(w / MAX_ANGULAR)
            clipped = np.clip(np.array(expected), -1.0, 1.0).astype(np.float32)
            assert live[:6].tolist() == clipped.tolist()
            if milestone.target in commanded:  # the run's first step is the replay's reset
                linear, angular = config.task.actions[int(data.actions[robot])]
                assert commanded[milestone.target][robot].tolist() == [linear, angular]
            compared += 1
    assert compared >= len(steps) * len(config.robots) - 3 * len(config.robots)
    # the replay steps through the live run's targets, plus each episode's stop command
    targets = {d.extras[CommitMilestone].target for d in steps}
    assert targets <= set(observed)
    assert len(set(observed) - targets) <= EPISODES + 1
    assert isinstance(env.marlspec_extras()[0], BagStep)


def test_the_example_records_a_live_run_and_replays_it_both_ways(tmp_path):
    script = ROOT / "examples" / "replay" / "record_ros_run.py"
    with isolated_domain():
        done = subprocess.run(
            [sys.executable, str(script)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=90,
            check=False,
        )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "recorded: 60 transitions" in done.stdout
    assert "recorded stream: 60 transitions, same digest: True" in done.stdout
    assert "transitions, 0 findings" in done.stdout.split("raw topics:")[1]
    assert (tmp_path / "connector.toml").read_text("utf-8") == replay_mapping(
        SimConfig(robots=3, rate=20.0).connector()
    )


def test_the_shipped_connector_mapping_is_the_generated_one():
    shipped = ROOT / "examples" / "replay" / "connector.toml"
    assert shipped.read_text("utf-8") == replay_mapping()


def test_a_mapping_needs_commands_that_carry_their_target():
    with pytest.raises(ValueError, match="carry no stamp"):
        replay_mapping(
            ConnectorConfig(
                command_type="geometry_msgs/msg/Twist",
                command_fields=CommandFields(stamp="", linear="linear.x", angular="angular.z"),
            )
        )


def test_a_run_whose_sim_died_replays_without_commits_going_back(tmp_path, domain):
    """After a step timeout the trainer rebuilds the env, which cannot connect to the dead sim;
    neither env's closing stop command may be stamped below the commands sent before it."""
    from marlspec.ros import SimFaults

    sim = SimConfig(robots=3, rate=0, faults=SimFaults(die_at=5))
    path = tmp_path / "run"
    with running_sim(sim, domain):
        config = sim.connector(
            domain_id=domain,
            step_timeout=0.5,
            connect_timeout=1.0,
            task=TaskConfig(arena_size=sim.arena_size, max_steps=50),
        )
        recorder = BagRecorder(path, storage="mcap")
        with Trainer(
            lambda: Ros2ParallelEnv(config, raw_sink=recorder), RandomAgent(1), [recorder]
        ) as trainer:
            summary = trainer.run(2, seed=0, raise_on_failure=False)
    assert "CommitTimeout" in [type(info.error).__name__ for info in summary.exceptions]
    mapping = tmp_path / "connector.toml"
    mapping.write_text(replay_mapping(config), encoding="utf-8")
    assert [f.clause for f in replay_bag(path, mapping).findings] == []
    assert [f.clause for f in replay_bag(path).findings] == []
