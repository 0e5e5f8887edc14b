"""The fault relay (``marlspec faults``) between the built-in sim and the connector, on real ROS 2:
no faults steps like direct; a dropped topic times the step out within its bound; duplicates
never make a transition; a delay shows in action_age; no relay process is left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import marlspec
from marlspec.errors import ContractViolation, StepTimeout
from marlspec.ros import (
    CommitTimeout,
    FaultRelay,
    FaultRule,
    FaultSchedule,
    Partition,
    RelayConfig,
    Ros2ParallelEnv,
    RosValidator,
    SimConfig,
    SimExited,
    SimStartError,
    Stall,
    TaskConfig,
    start_relay,
    through_relay,
)
from marlspec.ros.faults import FAULT_COUNTS, STATS_PREFIX
from marlspec.ros.testing import pid_alive, running_sim, wait_until

pytestmark = pytest.mark.timeout(60)

LOCKSTEP = SimConfig(robots=2, rate=0, seed=3)


def _trace(env: Ros2ParallelEnv, steps: int) -> list[np.ndarray]:
    observations, _ = env.reset(seed=5)
    trace = [np.concatenate([observations[a] for a in sorted(observations)])]
    for i in range(steps):
        observations, *_ = env.step({a: (i + k) % 5 for k, a in enumerate(env.agents)})
        trace.append(np.concatenate([observations[a] for a in sorted(observations)]))
    return trace


def test_without_faults_the_relay_steps_like_direct_and_leaves_nothing(domain):
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain)
        with Ros2ParallelEnv(connector) as env:
            direct = _trace(env, 8)
        relay, relayed = start_relay(connector, domain_id=domain)
        assert relayed.observation_topic == "/relay/{robot}/odom"
        env = Ros2ParallelEnv(relayed, sim=relay)  # the env owns the relay
        try:
            through = _trace(env, 8)
        finally:
            env.close()
        assert wait_until(lambda: not pid_alive(relay.pid), 5.0)
    np.testing.assert_allclose(np.stack(through), np.stack(direct))


def _said_count(relay: FaultRelay) -> int:
    """The fault count on the relay's last stats line so far (0 before its first)."""
    line = relay.tail()
    if not line.startswith(STATS_PREFIX):
        return 0
    stats = json.loads(line[len(STATS_PREFIX) :])
    return sum(int(r.get(k, 0)) for r in stats.values() for k in FAULT_COUNTS)


def test_a_relay_killed_before_a_clean_stop_still_says_what_its_faults_did(domain):
    # --faults marks a cell whose faults never fired "not exercised"; a relay that had to be
    # killed used to say nothing, so such a cell kept its status (a possible false PASS)
    schedule = FaultSchedule(rule=(FaultRule(topic="/robot_*/odom", duplicate=1.0),))
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain)
        relay, relayed = start_relay(connector, schedule, domain_id=domain)
        with Ros2ParallelEnv(relayed) as env:
            env.reset(seed=1)
            for _ in range(3):
                env.step(dict.fromkeys(env.agents, 0))
            # the relay says its counts at most every 0.2 s: kill it once it has said them all
            assert wait_until(lambda: _said_count(relay) >= 2 * 3, 5.0)
            os.kill(relay.pid, signal.SIGKILL)
            relay.close()
    assert relay.applied is not None
    assert relay.applied >= 2 * 3  # two robots' odometry, duplicated at each of 3 steps
    assert not relay.applied_final  # what it said before it was killed: a lower bound


def test_a_dropped_odometry_times_the_step_out_within_its_bound(domain):
    # message 0: the start-up commit, 1: the reset's; from 2 on robot_1's odometry is lost
    schedule = FaultSchedule(seed=1, rule=(FaultRule(topic="/robot_1/odom", start=2, drop=1.0),))
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain, step_timeout=1.0)
        relay, relayed = start_relay(connector, schedule, domain_id=domain)
        with Ros2ParallelEnv(relayed, sim=relay) as env:
            env.reset(seed=1)
            started = time.monotonic()
            with pytest.raises(StepTimeout) as caught:
                env.step(dict.fromkeys(env.agents, 0))
            took = time.monotonic() - started
        assert not pid_alive(relay.pid)
    assert took <= connector.step_timeout + 0.5
    assert "robot_1" in str(caught.value)


def test_duplicated_messages_never_make_a_transition(domain):
    schedule = FaultSchedule(seed=2, rule=(FaultRule(topic="/robot_*/odom", duplicate=1.0),))
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain, task=TaskConfig(max_steps=15))
        relay, relayed = start_relay(connector, schedule, domain_id=domain)
        with relay:
            envs: list[Ros2ParallelEnv] = []

            def factory() -> Ros2ParallelEnv:
                envs.append(Ros2ParallelEnv(relayed))
                return envs[-1]

            with marlspec.Trainer(
                factory, marlspec.RandomAgent(seed=0), [RosValidator()], validation="strict"
            ) as trainer:
                summary = trainer.run(episodes=2, seed=4)
                stats = envs[-1].stats
    assert summary.findings == ()
    assert summary.steps == 30
    assert stats.received >= 2 * 2 * summary.steps  # two robots, every message twice
    # the relay duplicated every odometry message; whether a copy lands before the next step
    # arms its target (ignored: that commit is answered) or after it (counted stale) is timing,
    # so `stats.stale` may be 0 on a busy machine; either way no copy made a transition
    # the relay's final count, said once it stopped carrying messages: the parent read what it
    # had last said, and a relay that never said its final line (a fresh-clone CI run read 8 of
    # at least 60) gave a count from the start of the run as if it were its last word
    assert relay.applied_final
    assert relay.applied is not None
    assert 2 * relay.applied >= stats.received  # each message it duplicated arrived twice


def test_a_delay_shows_in_action_age(domain):
    timed = SimConfig(robots=2, rate=20.0, seed=3)
    schedule = FaultSchedule(seed=3, rule=(FaultRule(topic="/robot_0/odom", delay=0.2),))
    with running_sim(timed, domain):
        connector = timed.connector(domain_id=domain)
        ages: dict[str, list[int]] = {"direct": [], "relay": []}
        for name in ages:
            relay, relayed = (
                start_relay(connector, schedule, domain_id=domain)
                if name == "relay"
                else (None, connector)
            )
            with Ros2ParallelEnv(relayed, sim=relay) as env:
                env.reset(seed=1)
                for _ in range(10):
                    env.step(dict.fromkeys(env.agents, 0))
                    age = env.marlspec_extras()[1]
                    ages[name].append(age.age["robot_0"])
    assert sorted(ages["direct"])[len(ages["direct"]) // 2] <= 2  # the median: load spikes
    assert min(ages["relay"][3:]) >= 4  # 0.2 s at 20 Hz: at least four commits behind


@pytest.mark.parametrize(
    ("rule", "error", "missing"),
    [
        (FaultRule(topic="/robot_1/odom", stall=Stall(at=2, duration=30.0)), StepTimeout, {1}),
        (
            # the first odometry message 2 to reach the relay starts it (either robot's: their
            # callbacks race), and every topic loses everything from then on
            FaultRule(topic="/robot_*/odom", partition=Partition(at=2, duration=30.0)),
            StepTimeout,
            {0, 1},
        ),
        (FaultRule(topic="/robot_0/odom", crash_at=3), SimExited, None),
    ],
    ids=["stall", "partition", "crash"],
)
def test_stalls_and_partitions_time_out_and_a_crash_is_reported_within_the_bound(
    domain, rule, error, missing
):
    # messages 0 and 1 (start-up, reset) pass; the stall holds from step 1's message on
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain, step_timeout=1.0)
        relay, relayed = start_relay(connector, FaultSchedule(rule=(rule,)), domain_id=domain)
        with Ros2ParallelEnv(relayed, sim=relay) as env:
            env.reset(seed=1)
            if error is SimExited:  # step 1 passes, step 2's message crashes the relay
                env.step(dict.fromkeys(env.agents, 0))
            started = time.monotonic()
            with pytest.raises(error) as caught:
                env.step(dict.fromkeys(env.agents, 0))
            assert time.monotonic() - started <= connector.step_timeout + 0.5
        if error is SimExited:
            assert relay.poll() == 3
        else:
            assert isinstance(caught.value, CommitTimeout)
            assert set(caught.value.missing) == {f"robot_{i}" for i in missing}
        assert not pid_alive(relay.pid)


def test_window_faults_counted_from_the_first_command_spare_the_reset(domain):
    # at message 0: counted from the relay's start, the stall would hold robot_1's reset
    # observation; counted from the first command, it holds the first step's
    rule = FaultRule(topic="/robot_1/odom", stall=Stall(at=0, duration=30.0))
    schedule = FaultSchedule(rule=(rule,), windows_from="command")
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain, step_timeout=1.0)
        relay, relayed = start_relay(connector, schedule, domain_id=domain)
        with Ros2ParallelEnv(relayed, sim=relay) as env:
            env.reset(seed=1)
            with pytest.raises(CommitTimeout) as caught:
                env.step(dict.fromkeys(env.agents, 0))
        assert set(caught.value.missing) == {"robot_1"}
        assert relay.applied is not None
        assert relay.applied > 0
        # a relay that carries nothing back has no first command: refused at its start
        lonely = FaultRelay(
            RelayConfig(forward=("/robot_0/odom",)), schedule, domain_id=domain, ready_timeout=5.0
        )
        with pytest.raises(SimStartError, match="windows_from"):
            lonely.start()
        assert not pid_alive(lonely.pid)


@pytest.mark.parametrize(
    "rule",
    [
        FaultRule(topic="/robot_0/odom", start=2, reorder=0.5),
        FaultRule(topic="/robot_0/odom", start=2, backwards=0.3, backwards_by=0.5),
    ],
    ids=["reorder", "backwards"],
)
def test_reordered_or_backdated_odometry_is_ros_2_and_discovery_finds_the_topics(domain, rule):
    timed = SimConfig(robots=2, rate=20.0, seed=3)
    schedule = FaultSchedule(seed=5, rule=(rule,))
    with running_sim(timed, domain):
        relay = FaultRelay(RelayConfig(discover="/robot_"), schedule, domain_id=domain).start()
        relayed = through_relay(timed.connector(domain_id=domain))
        with Ros2ParallelEnv(relayed, sim=relay) as env:

            def run() -> None:  # the timed sim streams: the reset may already see the fault
                env.reset(seed=1)
                for _ in range(40):
                    env.step(dict.fromkeys(env.agents, 0))

            with pytest.raises(ContractViolation) as caught:
                run()
        assert not pid_alive(relay.pid)
    assert "ROS-2" in {f.clause for f in caught.value.findings}


def test_the_marlspec_faults_command_relays_and_stops_cleanly_on_sigint(domain, tmp_path):
    schedule = tmp_path / "faults.toml"
    schedule.write_text('seed = 1\n[[rule]]\ntopic = "/robot_*/odom"\njitter = 0.005\n')
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain, connect_timeout=20.0)
        routes = [f"--forward=/{r}/odom" for r in connector.robots]
        routes += [f"--backward=/{r}/cmd_vel" for r in connector.robots]
        log = (tmp_path / "relay.log").open("wb")
        relay = subprocess.Popen(
            [sys.executable, "-m", "marlspec", "faults", "--schedule", str(schedule), *routes],
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
        try:
            with Ros2ParallelEnv(through_relay(connector)) as env:
                env.reset(seed=1)
                for _ in range(5):
                    env.step(dict.fromkeys(env.agents, 1))
                assert env.marlspec_extras()[0].target == 6
            relay.send_signal(signal.SIGINT)
            assert relay.wait(timeout=10) == 0, (tmp_path / "relay.log").read_text()
        finally:
            if relay.poll() is None:
                relay.kill()
                relay.wait(timeout=5)
            log.close()
    assert "/robot_0/odom -> /relay/robot_0/odom" in (tmp_path / "relay.log").read_text()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_faults_command_stops_at_a_signal_while_it_waits_for_its_topics(domain, signum):
    # the signal only set the flag the run loop reads: the topic wait went on to its bound
    # (and with --ready-timeout inf, which was taken, only SIGKILL ended it)
    command = [sys.executable, "-m", "marlspec", "faults", "--forward", "/nowhere/odom",
               "--ready-timeout", "40"]  # fmt: skip
    relay = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    try:
        # its DDS participant is up (FastDDS starts its threads): the wait has begun
        assert wait_until(lambda: len(os.listdir(f"/proc/{relay.pid}/task")) >= 6, timeout=30)
        start = time.monotonic()
        relay.send_signal(signum)
        _, err = relay.communicate(timeout=20)
        assert time.monotonic() - start < 10, "it waited on for its topics"
    finally:
        relay.kill()
    assert relay.returncode == 128 + signum, err
    assert err.strip().splitlines()[-1] in ("marlspec faults: interrupted",
                                            "marlspec faults: terminated (SIGTERM)")  # fmt: skip


def test_the_faults_command_refuses_an_endless_topic_wait():
    out = subprocess.run(
        [sys.executable, "-m", "marlspec", "faults", "--forward", "/x", "--ready-timeout", "inf"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "marlspec faults: ready_timeout must be a positive number of seconds, got inf"
    )
