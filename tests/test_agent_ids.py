"""Agent ids as the adapters read them: ``possible_agents`` once, when the env is adapted, and
``env.agents`` whenever it changes.

``possible_agents`` must be a non-empty collection of hashable ids (API-1; a numpy array of
ids is one: its truth value, which numpy refuses, is never asked) with no id twice (API-2), and
so must ``env.agents``, which is tested for ids listed twice only when it changed since the
last look (nothing is added to a step whose agents did not change). The corpus mutant
``ListsAgentTwice`` proves the check's path through the CLI.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from corpus import ReferenceAecEnv, ReferenceEnv

from marlspec import RandomAgent, Trainer
from marlspec.checks import FindingLog, Mode
from marlspec.envs import adapt
from marlspec.envs.base import WindowedIntegrityProbe
from marlspec.errors import ContractViolation


def _violation(env: Any) -> ContractViolation:
    with (
        Trainer(env, RandomAgent(seed=0), validation="collect") as trainer,
        pytest.raises(ContractViolation) as caught,
    ):
        trainer.run(episodes=2, seed=0)
    return caught.value


class ParallelTwiceAtReset(ReferenceEnv):
    def reset(self, seed: int | None = None, options: Any = None) -> Any:
        obs, infos = super().reset(seed, options)
        self.agents = ["agent_0", "agent_0", "agent_1", "agent_2"]
        return obs, infos


class ParallelTwiceAtStep(ReferenceEnv):
    def step(self, actions: Any) -> Any:
        result = super().step(actions)
        if self.t == 3:
            self.agents = [*self.agents, self.agents[0]]
        return result


class AecTwiceAtReset(ReferenceAecEnv):
    def reset(self, seed: int | None = None, options: Any = None) -> None:
        super().reset(seed, options)
        self.agents = ["agent_0", "agent_1", "agent_1", "agent_2"]


class AecTwiceAtStep(ReferenceAecEnv):
    def step(self, action: Any) -> None:
        super().step(action)
        if self.turns == 3 and "agent_0" in self.agents:
            self.agents = [*self.agents, "agent_0"]


@pytest.mark.parametrize(
    ("env", "agent"),
    [
        (ParallelTwiceAtReset, "agent_0"),
        (ParallelTwiceAtStep, "agent_0"),
        (AecTwiceAtReset, "agent_1"),
        (AecTwiceAtStep, "agent_0"),
    ],
)
def test_an_agent_listed_twice_in_env_agents_fails_api2(env: Any, agent: str) -> None:
    # a red team's parallel env passed; the AEC one was an unexplained EXC-1 KeyError (from
    # PettingZoo's own dead-step code, which removes an agent once)
    caught = _violation(env)
    assert caught.clause == "API-2"
    assert caught.findings[0].message.startswith(f"agent {agent!r} is listed twice in env.agents")
    assert caught.findings[0].agent == agent


class _NamedAlike:
    """An id object whose ``str()`` is another id's name."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __str__(self) -> str:
        return self.name


class _Nameless:
    def __str__(self) -> str:
        raise RuntimeError("no name")

    __repr__ = object.__repr__


def _with_possible(base: type[Any], possible: Any) -> Any:
    env = base()
    env.possible_agents = possible
    return env


@pytest.mark.parametrize("base", [ReferenceEnv, ReferenceAecEnv], ids=["parallel", "aec"])
@pytest.mark.parametrize(
    ("possible", "clause"),
    [
        ([], "API-1"),
        (None, "API-1"),
        (np.array([], dtype=str), "API-1"),
        ("agent_0", "API-1"),  # a string, not a list of ids
        (3, "API-1"),
        ([["agent_0"]], "API-1"),  # an id that cannot key a dict
        (["agent_0", "agent_1", "agent_0"], "API-2"),
        ([1, "1", 2], "API-2"),  # two ids, one name: a reproducer kept one's actions
        ([0, _Nameless(), 2], "API-2"),
    ],
    ids=[
        "empty",
        "none",
        "empty-array",
        "string",
        "int",
        "unhashable",
        "twice",
        "alike-names",
        "nameless",
    ],
)
def test_possible_agents_that_are_no_list_of_distinct_ids_fail_when_adapted(
    base: type[Any], possible: Any, clause: str
) -> None:
    with pytest.raises(ContractViolation) as caught:
        adapt(_with_possible(base, possible), FindingLog(Mode.COLLECT))
    assert caught.value.clause == clause


@pytest.mark.parametrize(
    ("possible", "name"),
    [([1, "1", 2], "1"), (["agent_0", "agent_1", _NamedAlike("agent_1")], "agent_1")],
    ids=["int-and-str", "object"],
)
def test_two_ids_that_print_alike_are_named_in_the_finding(possible: list[Any], name: str) -> None:
    """Reports, traces and reproducers name an agent by ``str(id)``: ``1`` and ``"1"`` were two
    agents to the env and one to a saved reproducer (the second's actions replaced the first's),
    silently."""
    with pytest.raises(ContractViolation) as caught:
        adapt(_with_possible(ReferenceEnv, possible), FindingLog(Mode.COLLECT))
    finding = caught.value.findings[0]
    assert finding.clause == "API-2"
    assert "are both named" in finding.message
    assert "str(id)" in finding.message
    assert finding.agent == name


def test_distinct_int_and_tuple_ids_are_accepted() -> None:
    adapted = adapt(_with_possible(ReferenceEnv, [0, 1, (2, "x")]), FindingLog(Mode.COLLECT))
    assert adapted.spec.possible_agents == (0, 1, (2, "x"))


class ParallelArrayIds(ReferenceEnv):
    def __init__(self) -> None:
        super().__init__()
        self.possible_agents = np.array(["agent_0", "agent_1", "agent_2"])

    def observe(self, agent: str) -> np.ndarray:
        return np.array([self.t, int(agent[-1]), self.rng.uniform(-1, 1)], dtype=np.float32)


class AecArrayIds(ReferenceAecEnv):
    def __init__(self) -> None:
        super().__init__()
        self.possible_agents = np.array(["agent_0", "agent_1", "agent_2"])

    def observe(self, agent: str) -> np.ndarray:
        return np.array([self.turns, int(agent[-1]), self.noise[agent]], dtype=np.float32)


@pytest.mark.parametrize("env", [ParallelArrayIds, AecArrayIds], ids=["parallel", "aec"])
def test_possible_agents_as_a_numpy_array_are_read_as_a_list(env: Any) -> None:
    # marlspec's own `if not possible:` raised numpy's "truth value of an array is ambiguous",
    # blamed on the env as "building the env failed"
    probe = WindowedIntegrityProbe(FindingLog(Mode.COLLECT), 4)
    spec = adapt(env(), FindingLog(Mode.COLLECT), probe).spec
    assert spec.possible_agents == ("agent_0", "agent_1", "agent_2")
    with Trainer(env, RandomAgent(seed=0)) as trainer:  # strict
        summary = trainer.run(episodes=2, seed=0)
    assert summary.ok
    assert summary.steps > 0
