"""The connector on real ROS 2 (rclpy over FastDDS on loopback) against the built-in sim.

Every test leases its own ROS domain (``isolated_domain``: a lock file per id, so concurrent runs
never hear each other) with discovery kept on this host; the sims are child processes that the
tests stop (their whole process group) whatever happens.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Iterator

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import marlspec
import marlspec.ros
from marlspec.ros import (
    DEFAULT_ACTIONS,
    ActionAge,
    ActionAgeMetrics,
    CommitMilestone,
    Ros2ParallelEnv,
    RosValidator,
    SimConfig,
    Stability,
    TaskConfig,
    stability_of,
)
from marlspec.ros.kinematics import MAX_ANGULAR, MAX_LINEAR
from marlspec.ros.testing import (
    OdometryRecorder,
    isolated_domain,
    leaked_threads,
    pid_alive,
    running_sim,
    wait_until,
)

pytestmark = pytest.mark.timeout(90)

LOCKSTEP = SimConfig(robots=3, rate=0)


@contextlib.contextmanager
def attached(
    domain: int, sim: SimConfig = LOCKSTEP, max_steps: int = 40, **changes: object
) -> Iterator[Ros2ParallelEnv]:
    with running_sim(sim, domain):
        task = TaskConfig(arena_size=sim.arena_size, max_steps=max_steps)
        env = Ros2ParallelEnv(sim.connector(domain_id=domain, task=task, **changes))
        try:
            yield env
        finally:
            env.close()


def script(seed: int, length: int = 200) -> list[int]:
    return [int(a) for a in np.random.default_rng(seed).integers(0, 5, size=length)]


def play(env: Ros2ParallelEnv, seed: int, actions: list[int]) -> list[np.ndarray]:
    observations, _ = env.reset(seed=seed)
    trace = [np.concatenate([observations[a] for a in env.possible_agents])]
    i = 0
    while env.agents:
        observations, *_ = env.step(
            {a: actions[(i + k) % len(actions)] for k, a in enumerate(env.agents)}
        )
        trace.append(np.concatenate([observations[a] for a in sorted(observations)]))
        i += 1
    return trace


def test_the_demo_env_trains_two_strict_episodes_with_no_findings():
    before = threading.enumerate()  # what other tests in this process left is not ours
    metrics, validator = ActionAgeMetrics(), RosValidator()
    trainer = marlspec.Trainer(
        marlspec.ros.demo_env,
        marlspec.RandomAgent(seed=0),
        [validator, metrics],
        validation="strict",
    )
    child = trainer.env.sim.pid
    with trainer:
        summary = trainer.run(episodes=2, seed=0)
    assert summary.ok, summary.findings
    assert summary.findings == ()
    assert summary.episodes == 2
    assert summary.steps == 2 * marlspec.ros.demo.DEMO_MAX_STEPS
    result = metrics.summary()
    assert result.mean is not None
    assert 1.0 <= result.mean < 2.0
    assert result.stability[Stability.WAITING] == 6
    assert wait_until(lambda: not pid_alive(child), 5.0)
    assert leaked_threads(besides=before) == []


def test_the_connector_passes_the_pettingzoo_parallel_api_test(domain):
    with attached(domain, max_steps=15) as env:
        parallel_api_test(env, num_cycles=20)


def test_same_seed_and_actions_give_the_same_episode(domain):
    actions = script(1)
    with attached(domain, max_steps=25) as env:
        first = play(env, 11, actions)
        again = play(env, 11, actions)
        other = play(env, 12, actions)
    assert len(first) == len(again) == 26
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])


def test_the_timer_sim_and_the_lockstep_sim_agree_for_a_fast_agent(domain):
    actions = script(2)
    with attached(domain, max_steps=20) as env:
        lockstep = play(env, 5, actions)
    # 10 Hz (dt 0.05) leaves the agent 100 ms a step to have its action applied at the next commit
    timer = SimConfig(rate=10, dt=0.05)
    with isolated_domain() as second, attached(second, timer, max_steps=20) as env:
        ages, late = [], []
        observations, _ = env.reset(seed=5)
        timed = [np.concatenate([observations[a] for a in env.possible_agents])]
        i = 0
        while env.agents:
            joint = {a: actions[(i + k) % len(actions)] for k, a in enumerate(env.agents)}
            observations, *_ = env.step(joint)
            ages += env.marlspec_extras()[1].age.values()
            # the sim reports the velocities it applied: a command it got after the target
            # commit was computed shows the previous command's (the documented non-guarantee)
            for agent, action in joint.items():
                v, w = DEFAULT_ACTIONS[action]
                applied = observations[agent][4:6]
                if not np.allclose(applied, [v / MAX_LINEAR, w / MAX_ANGULAR], atol=1e-6):
                    late.append((i, agent))
            timed.append(np.concatenate([observations[a] for a in sorted(observations)]))
            i += 1
    if set(ages) != {1} or late:
        pytest.skip(f"the machine was too busy: action_age {set(ages)}, late commands {late}")
    for a, b in zip(lockstep, timed, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_an_observation_of_an_older_commit_is_never_taken_under_jitter(domain):
    # 50 Hz with up to 30 ms of extra latency per message: one robot's commit k often arrives
    # after another robot's k + 1, so most steps wait through observations of older commits
    sim = SimConfig(robots=3, rate=50, latency=0.002, jitter=0.03, seed=4)
    recorder = OdometryRecorder(sim.robot_names, sim.period, domain)
    try:
        with attached(domain, sim, max_steps=60, step_timeout=3.0) as env:
            assert recorder.wait_ready(sim.robot_names, 10.0)
            env.reset(seed=4)
            rng = np.random.default_rng(0)
            checked = 0
            while env.agents:
                active = list(env.agents)
                observations, *_ = env.step({a: int(rng.integers(1, 5)) for a in active})
                milestone, age = env.marlspec_extras()
                for agent in active:
                    commit = milestone.observed[agent]
                    assert commit >= milestone.target
                    assert age.applied[agent] == milestone.target
                    assert wait_until(
                        lambda a=agent, c=commit: recorder.pose(a, c) is not None, 2.0
                    )
                    x, y = recorder.pose(agent, commit)
                    half = sim.arena_size / 2
                    np.testing.assert_allclose(
                        observations[agent][:2], [x / half, y / half], atol=1e-6
                    )
                    checked += 1
            stats = env.stats
    finally:
        recorder.close()
    assert checked >= 3 * 40
    assert stats.stale > 0  # older commits did arrive while steps waited, and were not taken


def test_a_slow_agent_shows_up_as_action_age_and_truncates_the_episode(domain):
    # the agent lets the timer sim run on before acting (waiting on the graph, not sleeping):
    # action_age is at least lag + 1, whatever the machine's load adds on top
    sim = SimConfig(robots=3, rate=50)
    lags = [0, 0, 3, 0, 12, 0, 0]
    with attached(domain, sim, max_steps=100) as env:
        env.reset(seed=0)
        ages, signals, cut = [], [], []
        while env.agents:
            step = len(ages)
            basis = env.marlspec_extras()[0].observed
            assert env.wait_for_commit(max(basis.values()) + lags[step], 5.0)
            active = list(env.agents)
            _, _, terminations, truncations, _ = env.step(dict.fromkeys(active, 0))
            milestone, age = env.marlspec_extras()
            assert isinstance(milestone, CommitMilestone)
            assert isinstance(age, ActionAge)
            assert dict(age.basis) == {a: basis[a] for a in active}
            assert all(age.age[a] >= lags[step] + 1 for a in active)
            assert all(age.stability[a] is stability_of(age.age[a]) for a in active)
            ages.append(max(age.age.values()))
            signals.append(age.signal)
            cut.append(all(truncations[a] or terminations[a] for a in active))
    first = next(i for i, s in enumerate(signals) if s is Stability.TRUNCATION)
    assert first <= 4  # a lag of 12 commits at step 4 makes action_age > 8 at the latest there
    assert cut[first]
    assert len(signals) == first + 1
    if first > 2:
        assert signals[2] >= Stability.WARNING  # a lag of 3 commits: action_age >= 4


def test_an_external_style_graph_with_no_reset_service_steps_by_commits(domain):
    # what a Gazebo world behind ros_gz offers: odometry on sim time, no commit-aware reset
    sim = SimConfig(robots=2, rate=50)
    with attached(
        domain,
        sim,
        max_steps=10,
        reset_type="",
        seed_parameter="",
        observation_qos=marlspec.ros.QosConfig(durability="volatile"),
        command_qos=marlspec.ros.QosConfig(durability="volatile"),
        executor="single",
    ) as env:
        before = env.newest_commit
        observations, _ = env.reset(seed=0)
        assert set(observations) == {"robot_0", "robot_1"}
        reset = env.marlspec_extras()[0]  # no reset: a fresh message past the newest seen
        assert reset.target > before
        assert min(reset.observed.values()) >= reset.target
        while env.agents:
            env.step(dict.fromkeys(env.agents, 1))
            milestone = env.marlspec_extras()[0]
            assert min(milestone.observed.values()) >= milestone.target


def test_close_stops_robots_and_threads_even_from_another_thread(domain):
    with attached(domain, max_steps=10) as env:
        with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
            env.step({})
        env.reset(seed=0)
        env.step(dict.fromkeys(env.agents, 1))
        closer = threading.Thread(target=env.close, name="closer")
        closer.start()
        closer.join(5.0)
        assert not closer.is_alive()
        env.close()
        assert env.closed
        with pytest.raises(RuntimeError, match="closed"):
            env.reset(seed=0)
    assert leaked_threads("marlspec-ros") == []


def test_the_trainer_with_validators_and_metrics_on_a_lockstep_sim(domain, tmp_path):
    metrics = ActionAgeMetrics(tmp_path / "age.csv")
    with running_sim(LOCKSTEP, domain):
        factory = functools.partial(
            Ros2ParallelEnv, LOCKSTEP.connector(domain_id=domain, task=TaskConfig(max_steps=30))
        )
        with marlspec.Trainer(
            factory, marlspec.RandomAgent(seed=1), [RosValidator(), metrics], validation="strict"
        ) as trainer:
            summary = trainer.run(episodes=3, seed=7)
    assert summary.findings == ()
    assert metrics.summary().mean == 1.0  # lockstep: every action applied at the next commit
    lines = (tmp_path / "age.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0] == "episode,step,agent,target,basis,applied,observed,action_age,stability"
    assert len(lines) == 1 + 3 * (3 + 3 * summary.steps // 3)
