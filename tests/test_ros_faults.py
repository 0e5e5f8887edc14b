"""Bad input on real ROS 2: stalls, deaths, silent robots, wrong names and types, commits going
back. Each ends in a clear error or finding within its bound, never in a hang."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import marlspec
from marlspec.errors import StepTimeout
from marlspec.ros import (
    CommitTimeout,
    Ros2ParallelEnv,
    RosGraphError,
    SimConfig,
    SimExited,
    SimFaults,
    embedded_env,
)
from marlspec.ros.testing import (
    leaked_threads,
    pid_alive,
    running_sim,
    wait_until,
)

pytestmark = pytest.mark.timeout(60)

LOCKSTEP = SimConfig(robots=3, rate=0)


@contextlib.contextmanager
def timed(bound: float) -> Iterator[None]:
    start = time.monotonic()
    yield
    assert time.monotonic() - start < bound


def test_a_stalled_sim_times_out_the_step_within_its_bound(domain):
    with running_sim(LOCKSTEP, domain) as sim:
        env = Ros2ParallelEnv(LOCKSTEP.connector(domain_id=domain, step_timeout=0.5))
        try:
            env.reset(seed=0)
            env.step(dict.fromkeys(env.agents, 1))
            sim.suspend()  # the sim process is frozen: no commit will come
            start = time.monotonic()
            with pytest.raises(CommitTimeout) as caught:
                env.step(dict.fromkeys(env.agents, 1))
            waited = time.monotonic() - start
            sim.resume()
        finally:
            env.close()
    assert 0.5 <= waited < 2.0
    error = caught.value
    assert isinstance(error, StepTimeout)
    assert error.call == "step"
    assert error.target == 3
    assert set(error.missing) == {"robot_0", "robot_1", "robot_2"}
    assert "commit >= 3" in str(error)
    assert "newest commit 2" in str(error)


def _running_threads(pid: int) -> list[str]:
    """The threads of ``pid`` that /proc says are not stopped."""
    running = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        state = (task / "stat").read_text().rsplit(")", 1)[1].split()[0]
        if state not in "TtZX":
            running.append(f"{task.name}:{state}")
    return running


def test_a_suspended_sim_has_every_thread_stopped_when_suspend_returns(domain):
    # SIGSTOP stops a process's threads one by one as each next runs: a suspend that returned
    # at once left DDS threads running that took the next action and committed it (the stalled-
    # sim test above then saw no timeout, once in a fresh-clone CI run)
    with running_sim(SimConfig(robots=3, rate=50), domain) as sim:
        for _ in range(40):
            sim.suspend()
            assert _running_threads(sim.pid) == []
            sim.resume()
            assert wait_until(lambda: _running_threads(sim.pid) != [], timeout=5.0)


def test_the_trainer_recovers_from_a_stalled_sim_through_its_factory():
    built: list[Ros2ParallelEnv] = []

    def factory() -> Ros2ParallelEnv:
        # the first sim stalls at commit 6 (reset at 1, then 5 steps); the rebuilt one does not
        faults = SimFaults(stall_at=6) if not built else SimFaults()
        env = embedded_env(
            SimConfig(robots=3, rate=0, faults=faults), max_steps=10, step_timeout=2.0
        )
        built.append(env)
        return env

    trainer = marlspec.Trainer(factory, marlspec.RandomAgent(seed=0), validation="strict")
    with trainer:
        summary = trainer.run(episodes=2, seed=0, raise_on_failure=False)
    assert summary.status.value == "completed"
    assert summary.episodes == 2
    failure = summary.exceptions[0]
    assert isinstance(failure.error, CommitTimeout)
    assert failure.recoverable
    assert (failure.episode, failure.step) == (0, 5)
    # a machine busy enough to time out the rebuilt sim too costs one more rebuild, no more
    assert len(built) == 1 + len(summary.exceptions)
    assert all(isinstance(info.error, CommitTimeout) for info in summary.exceptions)
    assert {f.clause for f in summary.findings} == {"TO-1"}
    if len(summary.exceptions) == 1:
        assert summary.steps == 5 + 10
    assert wait_until(lambda: all(env.closed for env in built), 10.0)
    assert wait_until(lambda: leaked_threads("marlspec-ros") == [], 5.0)


def test_a_dying_sim_is_reported_at_once_not_at_the_timeout():
    env = embedded_env(SimConfig(robots=3, rate=0, faults=SimFaults(die_at=4)), step_timeout=20.0)
    pid = env.sim.pid
    try:
        env.reset(seed=0)
        env.step(dict.fromkeys(env.agents, 1))
        env.step(dict.fromkeys(env.agents, 1))
        with timed(5.0), pytest.raises(SimExited) as caught:
            env.step(dict.fromkeys(env.agents, 1))
    finally:
        env.close()
    assert caught.value.returncode == 3
    assert "dying at commit 4" in str(caught.value)
    assert isinstance(caught.value, StepTimeout)
    assert not pid_alive(pid)


def test_reset_waits_bounded_for_a_robot_that_never_reports(domain):
    sim = SimConfig(robots=3, rate=0, faults=SimFaults(silent=("robot_2",)))
    with running_sim(sim, domain):
        # built without waiting for data (that wait fails the build: test_ros_gazebo.py); the
        # bound also covers finding the sim's services, which took over 1 s on a loaded machine
        # (then the reset service "did not answer" and no robot is named)
        config = sim.connector(domain_id=domain, reset_timeout=2.5, await_observations=False)
        env = Ros2ParallelEnv(config)
        try:
            with timed(5.0), pytest.raises(CommitTimeout) as caught:
                env.reset(seed=0)
        finally:
            env.close()
    assert caught.value.call == "reset"
    assert caught.value.missing == {"robot_2": None}
    assert "robot_2 (nothing received)" in str(caught.value)


def test_a_robot_missing_from_the_graph_fails_the_build_with_ros_4(domain):
    with running_sim(SimConfig(robots=2, rate=0), domain):
        config = LOCKSTEP.connector(domain_id=domain, connect_timeout=3.0)
        with timed(8.0), pytest.raises(RosGraphError) as caught:
            Ros2ParallelEnv(config)
    assert {f.clause for f in caught.value.findings} == {"ROS-4"}
    messages = " ".join(f.message for f in caught.value.findings)
    assert "nothing publishes /robot_2/odom" in messages
    assert "nothing subscribes /robot_2/cmd_vel" in messages
    assert leaked_threads("marlspec-ros") == []


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"observation_topic": "/{robot}/odometry"}, "topics of that type in the graph: /robot_0"),
        ({"observation_type": "sensor_msgs/msg/Imu"}, "is published as nav_msgs/msg/Odometry"),
        ({"command_type": "geometry_msgs/msg/Twist", "command_fields": None}, "is subscribed as"),
        ({"reset_service": "/nope/reset"}, "the service for /nope/reset is not available"),
    ],
)
def test_wrong_names_and_types_are_one_clear_ros_4_error_within_the_bound(
    domain, changes, expected
):
    if changes.get("command_fields", 0) is None:
        changes["command_fields"] = marlspec.ros.CommandFields(
            stamp="", linear="linear.x", angular="angular.z"
        )
    with running_sim(LOCKSTEP, domain):
        config = LOCKSTEP.connector(domain_id=domain, connect_timeout=3.0, **changes)
        with timed(8.0), pytest.raises(RosGraphError) as caught:
            Ros2ParallelEnv(config)
    assert {f.clause for f in caught.value.findings} == {"ROS-4"}
    assert expected in str(caught.value) + " ".join(f.message for f in caught.value.findings)


def test_commits_going_backwards_fail_the_run_with_ros_2():
    def factory() -> Ros2ParallelEnv:
        return embedded_env(SimConfig(robots=3, rate=0, faults=SimFaults(backwards_at=5)))

    with marlspec.Trainer(factory, marlspec.RandomAgent(seed=0), validation="strict") as trainer:
        summary = trainer.run(episodes=2, seed=0, raise_on_failure=False)
    assert summary.status.value == "failed"
    assert [f.clause for f in summary.findings] == ["ROS-2"]
    finding = summary.findings[0]
    assert finding.agent == "robot_0"
    assert "commit 2 arrived after commit 5" in finding.message
