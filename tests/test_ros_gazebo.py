"""Attaching to any graph by configuration: the Gazebo-style sim, reset protocols, services with
requests and commit sources, on real ROS 2 (rclpy over FastDDS, each test in its own domain)."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import marlspec.ros.demo
from marlspec.ros import (
    QosConfig,
    Ros2ParallelEnv,
    RosGraphError,
    ServiceCall,
    SimConfig,
    load_config,
)
from marlspec.ros.simconfig import GAZEBO_LAYOUT
from marlspec.ros.testing import leaked_threads, running_sim

pytestmark = pytest.mark.timeout(180)

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "ros" / "gazebo_style.toml"
GAZEBO = SimConfig(robots=3, rate=20, style="gazebo")


@contextlib.contextmanager
def connected(config: object) -> Iterator[Ros2ParallelEnv]:
    env = Ros2ParallelEnv(config)  # type: ignore[arg-type]
    try:
        yield env
    finally:
        env.close()


def steps(env: Ros2ParallelEnv, count: int) -> list[tuple[int, dict[str, int]]]:
    seen = []
    for _ in range(count):
        env.step(dict.fromkeys(env.agents, 1))
        milestone = env.marlspec_extras()[0]
        seen.append((milestone.target, dict(milestone.observed)))
    return seen


def test_the_example_config_is_the_gazebo_style_layout():
    example = load_config(EXAMPLE)
    expected = GAZEBO.connector()
    for key in (*GAZEBO_LAYOUT, "robots", "commit_period"):
        assert getattr(example, key) == getattr(expected, key), key
    assert example.connect_timeout < 10.0  # below marlspec check's default --timeout


def test_fresh_envs_attach_by_the_config_file_and_reset_the_first_time(domain):
    # the observed bug: with reliable QoS the first reset of a fresh env took a late pre-reset
    # message (sim time 71 commits on) and then saw commit 1: ROS-2 "went backwards"
    config = load_config(EXAMPLE).replace(domain_id=domain)
    assert config.observation_qos.reliability == "reliable"
    with running_sim(GAZEBO, domain):
        for attempt in range(8):
            with connected(config) as env:
                observations, _ = env.reset(seed=attempt)
                assert set(observations) == set(config.robots)
                reset = env.marlspec_extras()[0]
                # sim time restarted at 0: the reset's observations are of its first commits
                assert max(reset.observed.values()) <= 3, (attempt, dict(reset.observed))
                for target, observed in steps(env, 5):
                    assert min(observed.values()) >= target
                assert env.stats.before_reset >= 0
    assert leaked_threads("marlspec-ros") == []


def test_a_second_reset_goes_back_to_sim_time_zero_and_wait_for_commit_wakes_on_arrival(domain):
    config = load_config(EXAMPLE).replace(domain_id=domain)
    with running_sim(GAZEBO, domain), connected(config) as env:
        env.reset(seed=0)
        steps(env, 10)
        assert env.newest_commit >= 10
        env.reset(seed=0)
        assert max(env.marlspec_extras()[0].observed.values()) <= 3
        start = time.monotonic()
        assert env.wait_for_commit(env.newest_commit + 1, 5.0)  # 20 Hz: a commit in ~50 ms
        assert time.monotonic() - start < 2.0


def test_a_reset_protocol_that_does_not_fit_the_graph_times_out_and_says_why(domain):
    # the built-in sim's own layout keeps its commits going up on a reset: no stamp goes back
    sim = SimConfig(robots=2, rate=20)
    config = sim.connector(
        domain_id=domain,
        reset_protocol="stamps_back",
        reset_timeout=1.0,
        observation_qos=QosConfig(durability="volatile"),
    )
    with running_sim(sim, domain), connected(config) as env:
        env.step  # noqa: B018 - the env is built: the first message of every robot came
        with pytest.raises(Exception, match="reset_protocol") as caught:
            env.reset(seed=0)
    assert type(caught.value).__name__ == "CommitTimeout"


def test_pause_and_unpause_call_services_with_request_fields(domain):
    pause = ServiceCall("/marlspec_sim/pause", "std_srvs/srv/SetBool", {"data": True})
    unpause = ServiceCall("/marlspec_sim/pause", "std_srvs/srv/SetBool", (("data", False),))
    config = load_config(EXAMPLE).replace(domain_id=domain, pause=pause, unpause=unpause)
    with running_sim(GAZEBO, domain), connected(config) as env:
        env.reset(seed=0)
        env.pause()
        paused_at = env.newest_commit
        assert not env.wait_for_commit(paused_at + 3, 0.5)  # 10 commits' time: none came
        env.unpause()
        assert env.wait_for_commit(paused_at + 3, 5.0)


def test_a_request_field_the_service_type_lacks_fails_the_build(domain):
    config = load_config(EXAMPLE).replace(
        domain_id=domain, reset_request={"reset": {"all": True}}, connect_timeout=2.0
    )
    with running_sim(GAZEBO, domain), pytest.raises(ValueError, match="no field 'reset'"):
        Ros2ParallelEnv(config)
    assert leaked_threads("marlspec-ros") == []


def test_the_clock_can_be_the_commit_source(domain):
    config = load_config(EXAMPLE).replace(domain_id=domain, commit_source="clock")
    with running_sim(GAZEBO, domain), connected(config) as env:
        env.reset(seed=0)
        for target, observed in steps(env, 5):
            assert min(observed.values()) >= target


def test_an_observation_before_the_first_clock_message_is_not_offered():
    # it was offered as commit -1, and a stamps_back reset then waited for the clock to go
    # back below -1 (a CommitTimeout in the fresh-clone CI when odometry matched before /clock)
    from types import SimpleNamespace

    from marlspec.ros._deps import load_interface
    from marlspec.ros.board import CommitBoard
    from marlspec.ros.bridge import Bridge
    from marlspec.ros.commit import CommitCodec
    from marlspec.ros.sources import ClockTracker

    config = load_config(EXAMPLE).replace(commit_source="clock")
    robot = config.robots[0]
    board = CommitBoard([robot])
    bridge = SimpleNamespace(  # the parts of a Bridge its reader uses, without a ROS node
        config=config,
        codec=CommitCodec.from_seconds(config.commit_period),
        clock=ClockTracker(),
        arrivals=None,
        board=board,
        joins=None,
        _sink=None,
        _observation_type=None,
    )
    on_observation = Bridge._reader(bridge, robot, "odom")
    odometry = load_interface(config.observation_type)()
    on_observation(odometry)
    with pytest.raises(RuntimeError, match="none yet"):
        board.epoch_restart()  # nothing was offered
    clock = load_interface("rosgraph_msgs/msg/Clock")()
    clock.clock.sec = 2
    bridge.clock.on_clock(clock)
    on_observation(odometry)
    board.epoch_restart()  # the robot has a message now, of the clock's commit
    assert board.restart_note() == ""


@pytest.mark.parametrize(
    ("sim", "changes"),
    [
        # dt = 1 s: commit k is stamped k s, so header.stamp.sec is a commit counter
        (
            SimConfig(robots=2, rate=0, dt=1.0),
            {"commit_source": "field", "commit_field": "header.stamp.sec"},
        ),
        # plain Twist in lockstep: one message per robot per command, counted on arrival (a
        # volatile lockstep graph publishes nothing before it is commanded)
        (
            SimConfig(robots=2, rate=0, style="gazebo"),
            {"commit_source": "arrival", "reset_protocol": "fresh", "await_observations": False},
        ),
    ],
)
def test_a_counter_field_or_the_arrival_count_can_be_the_commit_source(domain, sim, changes):
    config = sim.connector(domain_id=domain, **changes)
    with running_sim(sim, domain), connected(config) as env:
        env.reset(seed=0)
        seen = steps(env, 4)
    assert all(min(observed.values()) >= target for target, observed in seen)
    targets = [t for t, _ in seen]
    assert targets == list(range(targets[0], targets[0] + 4))


def test_a_robot_that_never_publishes_fails_the_build_with_ros_4_in_its_bound(domain):
    from marlspec.ros import SimFaults

    sim = SimConfig(robots=3, rate=0, faults=SimFaults(silent=("robot_2",)))
    with running_sim(sim, domain):
        start = time.monotonic()
        with pytest.raises(RosGraphError) as caught:
            Ros2ParallelEnv(sim.connector(domain_id=domain, connect_timeout=2.0))
        assert time.monotonic() - start < 6.0
    assert [(f.clause, f.agent) for f in caught.value.findings] == [("ROS-4", "robot_2")]
    assert "no message of 'robot_2' arrived" in caught.value.findings[0].message


def test_graph_errors_name_qos_policies_and_services_that_have_a_server(domain):
    config = load_config(EXAMPLE).replace(
        domain_id=domain,
        connect_timeout=2.0,
        observation_qos=QosConfig(durability="transient_local"),  # the bridge offers volatile
    )
    with running_sim(GAZEBO, domain), pytest.raises(RosGraphError) as caught:
        Ros2ParallelEnv(config)
    assert "QoS ['reliable', 'volatile']" in caught.value.findings[0].message

    config = load_config(EXAMPLE).replace(
        domain_id=domain, connect_timeout=2.0, reset_service="/nope/reset"
    )
    with running_sim(GAZEBO, domain), pytest.raises(RosGraphError) as caught:
        Ros2ParallelEnv(config)
    (finding,) = caught.value.findings
    assert finding.clause == "ROS-4"
    assert "/nope/reset has no server; its clients: ours" in finding.message
    listed = finding.message.split("services with a server in the graph: ")[1]
    assert "/reset_simulation" in listed
    assert "/nope/reset" not in listed


def test_the_gazebo_demo_target_reads_the_example_file_and_its_packaged_copy_is_the_same():
    from marlspec.ros.demo import gazebo_demo_config, gazebo_sim_for

    assert gazebo_demo_config() == EXAMPLE  # a source checkout: the example file itself
    packaged = Path(marlspec.ros.demo.__file__).with_name("gazebo_style.toml")
    assert packaged.read_bytes() == EXAMPLE.read_bytes()
    sim = gazebo_sim_for(load_config(EXAMPLE))
    assert sim.style == "gazebo"
    assert sim.connector().robots == load_config(EXAMPLE).robots
    assert sim.period == load_config(EXAMPLE).commit_period
    assert sim.seed is not None  # one world: two fresh starts place the robots alike (DET-1)


def test_the_built_in_sim_cannot_stand_in_for_robots_it_does_not_name():
    from marlspec.ros.demo import gazebo_sim_for

    with pytest.raises(ValueError, match="<prefix>0"):
        gazebo_sim_for(load_config(EXAMPLE).replace(robots=("alpha", "beta")))


@pytest.mark.timeout(900)
def test_marlspec_check_certifies_the_gazebo_style_target_attached_by_its_file_alone():
    # one fresh start of what docs/ros2.md reports 20 of 20 of
    out = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", "marlspec.ros:gazebo_demo_env", "--json", "-"],
        capture_output=True,
        text=True,
        check=False,
        timeout=800,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["verdict"] == "pass"
    assert report["violations"] == []
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses["TC-2"] == statuses["DET-1"] == statuses["TO-1"] == "pass"
    assert report["coverage"]["second_episode"]
