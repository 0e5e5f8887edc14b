"""Values nobody designed the checks for: ints past a float's range, values whose repr raises.

An int of 10**400 is a real number, but no float holds it: a learner's sum of rewards overflows
and ``math.isfinite`` raises on it. Before, the trainer raised ``OverflowError`` out of ``run``
with validation off, the validators raised it as their own failure, and ``marlspec check``
exited 3 (internal error); now it is TC-5, and the returns are what float arithmetic reaches.
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_run import marlspec
from corpus import ReferenceEnv

from marlspec import Callback, EventDigest, RandomAgent, RunStatus, Trainer
from marlspec.checks import reward_findings
from marlspec.checks.findings import brief


class _NoRepr:
    """Not a number, and its repr raises."""

    def __repr__(self) -> str:
        raise RuntimeError("no repr for you")


@pytest.mark.parametrize(
    ("reward", "says"),
    [
        (10**400, "<an int of 1329 bits>"),  # printable but past a float's range
        (10**5000, "<an int of 16610 bits>"),  # Python refuses to print it
        (-(10**400), "<an int of 1329 bits>"),
        (Fraction(10**400, 3), "Fraction("),
        (_NoRepr(), "<_NoRepr whose repr() raised>"),
    ],
    ids=["int-1e400", "int-1e5000", "negative-int", "fraction", "repr-raises"],
)
def test_a_reward_no_float_holds_or_no_repr_prints_is_tc5(reward: Any, says: str) -> None:
    (finding,) = reward_findings({"a": reward})
    assert (finding.clause, finding.agent) == ("TC-5", "a")
    assert says in finding.message
    assert len(finding.message) < 200  # cut, not 400 digits


def test_a_finite_reward_is_still_not_a_finding() -> None:
    assert reward_findings({"a": 10**300, "b": Fraction(1, 3), "c": -1.5}) == []
    assert brief("x" * 500).endswith("...")


class _HugeReward(ReferenceEnv):
    """An int reward of 10**400 at step 2, positive for agent_0 and negative for agent_1."""

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == 2:
            rewards.update({"agent_0": 10**400, "agent_1": -(10**400)})
        return obs, rewards, terms, truncs, infos


def test_validation_off_sums_a_huge_int_reward_as_floats_do() -> None:
    with Trainer(_HugeReward(), RandomAgent(seed=0), validation=None) as trainer:
        summary = trainer.run(episodes=1, seed=0)
    assert summary.status is RunStatus.COMPLETED
    (returns,) = summary.returns
    assert returns["agent_0"] == float("inf")
    assert returns["agent_1"] == float("-inf")


@pytest.mark.parametrize("validation", ["strict", "collect"])
def test_validators_report_a_huge_int_reward_as_tc5_not_as_their_own_failure(
    validation: str,
) -> None:
    with Trainer(_HugeReward(), RandomAgent(seed=0), validation=validation) as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    assert {f.clause for f in summary.findings} == {"TC-5"}
    assert {f.agent for f in summary.findings} == {"agent_0", "agent_1"}
    assert not [e for e in summary.exceptions if type(e.error) is OverflowError]


ENV = """
import functools
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class HugeReward(ParallelEnv):
    metadata = {"name": "huge_reward_v0"}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)

    @functools.cache
    def action_space(self, agent):
        return spaces.Discrete(3)

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        self.t = 0
        return {a: np.zeros(2, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        done = self.t >= 5
        obs = {a: np.zeros(2, np.float32) for a in self.agents}
        rewards = {a: 10**5000 if self.t == 3 else 0.0 for a in self.agents}
        terms = {a: done for a in self.agents}
        truncs = {a: False for a in self.agents}
        infos = {a: {} for a in self.agents}
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, infos
"""


def test_check_reports_a_huge_int_reward_as_tc5_with_exit_1(tmp_path) -> None:
    (tmp_path / "huge_env.py").write_text(ENV)
    out = marlspec("check", "huge_env:HugeReward", "--json", "-", cwd=tmp_path)
    assert out.returncode == 1, out.stdout[-1000:] + out.stderr[-2000:]  # was 3: internal
    report = json.loads(out.stdout)
    assert report["verdict"] == "fail"
    failed = {c["name"] for c in report["checks"] if c["status"] == "fail"}
    assert failed == {"TC-5"}


class _OddFlag(ReferenceEnv):
    """A termination flag at step 2 that is no bool and cannot be printed."""

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.t == 2:
            terms["agent_0"] = _NoRepr()
        return obs, rewards, terms, truncs, infos


def test_a_flag_whose_repr_raises_is_api5_not_a_validator_failure() -> None:
    with Trainer(_OddFlag(), RandomAgent(seed=0), validation="strict") as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    (finding,) = summary.findings
    assert (finding.clause, finding.agent) == ("API-5", "agent_0")
    assert "_NoRepr whose repr() raised" in finding.message


class _ObjectObservations(ReferenceEnv):
    """Observations that are object arrays holding a list the env keeps and edits later."""

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed=seed, options=options)
        self.kept = {a: [0] for a in obs}
        return self._wrap(), infos

    def _wrap(self):
        out = {}
        for agent, inner in self.kept.items():
            array = np.empty(1, dtype=object)
            array[0] = inner
            out[agent] = array
        return out

    def step(self, actions):
        _, rewards, terms, truncs, infos = super().step(actions)
        for inner in self.kept.values():
            inner.append(self.t)  # rewrites what it returned one call earlier
        self.kept = {a: [self.t] for a in self.agents}
        return self._wrap(), rewards, terms, truncs, infos


class _Keep(Callback):
    def __init__(self) -> None:
        self.first: Any = None

    def on_reset(self, data: Any) -> None:
        self.first = data.observations


@pytest.mark.parametrize("validation", [None, "collect"])
def test_an_object_array_observation_is_frozen_deeply_and_its_rewrite_is_tc7(
    validation: str | None,
) -> None:
    keep = _Keep()
    with Trainer(_ObjectObservations, RandomAgent(seed=0), validation=validation,
                 callbacks=[keep]) as trainer:  # fmt: skip
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    for agent, observation in keep.first.items():  # the record kept what reset returned
        assert list(observation[0]) == [0], agent
        assert not observation.flags.writeable
    if validation is not None:  # and the rewrite is seen (SP-1 too: the Box holds no objects)
        assert "TC-7" in {f.clause for f in summary.findings}


class _ScriptedRewards(ReferenceEnv):
    """Rewards from a list, one per step, the same for every agent."""

    def __init__(self, rewards: list[Any]) -> None:
        super().__init__()
        self.script = rewards

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        value = self.script[min(self.t - 1, len(self.script) - 1)]
        return obs, dict.fromkeys(rewards, value), terms, truncs, infos


def _data_digest(rewards: list[Any]) -> str:
    digest = EventDigest(data=True)
    with Trainer(lambda: _ScriptedRewards(rewards), RandomAgent(seed=0), [digest],
                 validation=None) as trainer:  # fmt: skip
        trainer.run(episodes=1, seed=0)
    return digest.hexdigest


def test_the_data_digest_tells_apart_rewards_a_float_cannot_and_survives_huge_ints() -> None:
    # rewards a float holds hash as that float, as they always have: an int 1 as 1.0
    assert _data_digest([1, 2]) == _data_digest([1.0, 2.0])
    # 2**53 + 1 is no float: as float() it hashed like 2**53
    assert _data_digest([2**53]) != _data_digest([2**53 + 1])
    assert _data_digest([10**400]) != _data_digest([10**400 + 1])  # was OverflowError
    assert _data_digest([10**5000]) == _data_digest([10**5000])


CORRECT_ODD_ENVS = f"""
import functools, sys
from fractions import Fraction
from gymnasium import spaces
sys.path.insert(0, {str(Path(__file__).resolve().parent.parent / "conformance" / "envs")!r})
from reference import ReferenceEnv


class FractionRewards(ReferenceEnv):
    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        return obs, {{a: Fraction(int(v), 2) for a, v in rewards.items()}}, terms, truncs, infos


class GraphActions(ReferenceEnv):
    @functools.cache
    def action_space(self, agent):
        return spaces.Graph(spaces.Box(0, 1, (2,)), spaces.Discrete(2))

    def outcome(self, actions):
        return super().outcome({{a: 1 for a in actions}})
"""


@pytest.mark.parametrize("name", ["FractionRewards", "GraphActions"])
def test_correct_envs_with_odd_values_pass(tmp_path, name) -> None:
    # a red team's false FAILs: a Fraction crossed as a placeholder (TC-5: "not a real number"),
    # and marlspec's own Graph action lost its GraphInstance type when frozen (SP-4)
    (tmp_path / "odd_envs.py").write_text(CORRECT_ODD_ENVS)
    out = marlspec("check", f"odd_envs.py:{name}", "--json", "-", cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-1500:] + out.stderr[-1500:]
    assert json.loads(out.stdout)["verdict"] == "pass"


def test_a_named_tuple_stays_one_when_frozen() -> None:
    from gymnasium.spaces import GraphInstance

    from marlspec.contracts import freeze

    value = GraphInstance(np.zeros((2, 2)), np.zeros(1, np.int64), np.array([[0, 1]]))
    frozen = freeze(value)
    assert type(frozen) is GraphInstance
    assert not frozen.nodes.flags.writeable
