"""The ROS clause checks are proven on known-bad envs, each failing with exactly its clause.

The envs here are pure Python (no ROS): a commit-stepped ``ParallelEnv`` that offers the
connector's extras, and single-bug mutants of it. The real connector runs the same validator in
``test_ros_env.py``; ROS-2 and ROS-4, which are about the wire and the graph, are proven on the
real sim in ``test_ros_faults.py``.
"""

from __future__ import annotations

import csv
import functools
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from marlspec import RandomAgent, Trainer
from marlspec.contracts.extras import Extras
from marlspec.contracts.records import ResetData
from marlspec.ros import (
    ActionAge,
    ActionAgeMetrics,
    CommitMilestone,
    RosValidator,
    Stability,
    ros_findings,
)

pytestmark = pytest.mark.timeout(60)


class CommitEnv(ParallelEnv):
    """Two agents; the sim advances ``lag`` commits while each action is computed."""

    metadata = {"name": "commit_env_v0"}  # noqa: RUF012

    def __init__(self, lag: int = 0, max_steps: int = 12) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self.lag = lag
        self.max_steps = max_steps
        self.commit = 0
        self.given: dict[str, int] = {}
        self.t = 0
        self.extras: tuple[object, ...] = ()

    @functools.cache  # noqa: B019
    def observation_space(self, agent):
        return spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent):
        return spaces.Discrete(2)

    def obs(self):
        return np.array([min(1.0, self.commit / 1000)], dtype=np.float32)

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self.commit += 5
        self.t = 0
        self.given = dict.fromkeys(self.agents, self.commit)
        self.extras = self.reset_extras()
        return {a: self.obs() for a in self.agents}, {a: {} for a in self.agents}

    def reset_extras(self) -> tuple[object, ...]:
        return (
            CommitMilestone(self.commit, dict(self.given)),
            ActionAge.waiting(tuple(self.agents)),
        )

    def step(self, actions):
        self.commit += self.lag  # the world moved on while the agents computed
        target = self.commit + 1
        self.commit = target
        basis = {a: self.given[a] for a in self.agents}
        age = ActionAge.measure(basis, dict.fromkeys(self.agents, target))
        self.t += 1
        cut = self.t >= self.max_steps or age.signal is Stability.TRUNCATION
        observed = dict.fromkeys(self.agents, target)
        self.extras = self.step_extras(target, observed, age)
        self.given.update(observed)
        active = list(self.agents)
        self.agents = [] if cut else active
        return (
            {a: self.obs() for a in active},
            dict.fromkeys(active, 0.0),
            dict.fromkeys(active, False),
            dict.fromkeys(active, cut),
            {a: {} for a in active},
        )

    def step_extras(self, target: int, observed: dict[str, int], age: ActionAge):
        return (CommitMilestone(target, observed), age)

    def marlspec_extras(self):
        return self.extras


class ReturnsEarly(CommitEnv):
    """Hands back the observation of the commit before the target (ROS-1)."""

    def step_extras(self, target, observed, age):
        return (CommitMilestone(target, {a: target - 1 for a in observed}), age)


class StaleReset(CommitEnv):
    """Takes an observation from before the reset as initial (ROS-1)."""

    def reset_extras(self):
        return (
            CommitMilestone(self.commit, {a: self.commit - 2 for a in self.given}),
            ActionAge.waiting(tuple(self.agents)),
        )


class NoMilestone(CommitEnv):
    """Offers action_age but no milestone (ROS-1)."""

    def step_extras(self, target, observed, age):
        return (age,)


class WrongStability(CommitEnv):
    """Reports stability 0 whatever the age (ROS-3)."""

    def step_extras(self, target, observed, age):
        fixed = ActionAge(age.basis, age.applied, age.age, dict.fromkeys(age.age, Stability.NORMAL))
        return (CommitMilestone(target, observed), fixed)


class WrongBasis(CommitEnv):
    """Claims the actions were computed from a fresher observation than the one given (ROS-3)."""

    def step_extras(self, target, observed, age):
        basis = {a: v if self.t < 3 else v + 1 for a, v in age.basis.items()}
        return (CommitMilestone(target, observed), ActionAge.measure(basis, age.applied))


class NeverTruncates(CommitEnv):
    """Keeps the episode going with action_age above 8 (ROS-3)."""

    def step(self, actions):
        out = super().step(actions)
        if not self.agents and self.t < self.max_steps:  # it was cut by stability: undo it
            self.agents = list(self.possible_agents)
            return (*out[:3], dict.fromkeys(out[3], False), out[4])
        return out


class NotWaitingAfterReset(CommitEnv):
    """Says 'normal' before any action was applied (ROS-3)."""

    def reset_extras(self):
        return (
            CommitMilestone(self.commit, dict(self.given)),
            ActionAge(stability=dict.fromkeys(self.agents, Stability.NORMAL)),
        )


def run(env_cls: type[CommitEnv], **kwargs: Any):
    validator = RosValidator()
    trainer = Trainer(
        functools.partial(env_cls, **kwargs),
        RandomAgent(seed=0),
        [validator],
        validation="strict",
    )
    with trainer:
        summary = trainer.run(episodes=2, seed=0, raise_on_failure=False)
    return summary


@pytest.mark.parametrize("lag", [0, 3, 12])
def test_a_commit_stepped_env_that_keeps_the_contract_passes(lag):
    summary = run(CommitEnv, lag=lag)
    assert summary.findings == ()
    assert summary.status.value == "completed"


@pytest.mark.parametrize(
    ("mutant", "kwargs", "clause"),
    [
        (ReturnsEarly, {}, "ROS-1"),
        (StaleReset, {}, "ROS-1"),
        (NoMilestone, {}, "ROS-1"),
        (WrongStability, {"lag": 2}, "ROS-3"),
        (WrongBasis, {"lag": 2}, "ROS-3"),
        (NeverTruncates, {"lag": 9}, "ROS-3"),
        (NotWaitingAfterReset, {}, "ROS-3"),
    ],
)
def test_each_mutant_fails_with_exactly_its_clause(mutant, kwargs, clause):
    summary = run(mutant, **kwargs)
    assert {f.clause for f in summary.findings} == {clause}
    assert not summary.ok


def test_a_lag_above_eight_commits_truncates_the_episode_at_its_first_step():
    metrics = ActionAgeMetrics()
    with Trainer(
        functools.partial(CommitEnv, lag=8), RandomAgent(seed=0), [RosValidator(), metrics]
    ) as trainer:
        summary = trainer.run(episodes=2, seed=0)
    assert summary.steps == 2
    result = metrics.summary()
    assert result.max == 9
    assert result.truncated_episodes == 2
    assert result.stability[Stability.TRUNCATION] == 4


def test_ros_findings_on_a_bare_record():
    record = ResetData(
        0,
        ("a",),
        ("a",),
        {"a": 0},
        {"a": {}},
        extras=Extras([CommitMilestone(7, {"a": 3})]),
    )
    assert [f.clause for f in ros_findings(record)] == ["ROS-1", "ROS-3"]


def test_the_metrics_callback_writes_one_row_per_agent_and_step(tmp_path):
    path = tmp_path / "age" / "metrics.csv"
    metrics = ActionAgeMetrics(path)
    with Trainer(
        functools.partial(CommitEnv, lag=1, max_steps=5), RandomAgent(seed=0), [metrics]
    ) as trainer:
        trainer.run(episodes=2, seed=0)
    with path.open(encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 2 * (2 + 5 * 2)  # per episode: 2 reset rows, 5 steps x 2 agents
    reset_rows = [r for r in rows if r["step"] == ""]
    assert {r["stability"] for r in reset_rows} == {"-1"}
    step_rows = [r for r in rows if r["step"] != ""]
    assert {r["action_age"] for r in step_rows} == {"2"}
    assert {r["stability"] for r in step_rows} == {"1"}
    assert all(int(r["applied"]) - int(r["basis"]) == 2 for r in step_rows)
    summary = metrics.summary()
    assert summary.mean == 2.0
    assert summary.samples == 20
    assert "mean 2.000" in str(summary)
