"""Agent ids as the adapters read them: ``possible_agents`` once, when the env is adapted.

``possible_agents`` must be a non-empty collection of hashable ids (API-1; a numpy array of
ids is one: its truth value, which numpy refuses, is never asked).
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
    ],
    ids=["empty", "none", "empty-array", "string", "int", "unhashable"],
)
def test_possible_agents_that_are_no_list_of_ids_fail_api1_when_adapted(
    base: type[Any], possible: Any, clause: str
) -> None:
    with pytest.raises(ContractViolation) as caught:
        adapt(_with_possible(base, possible), FindingLog(Mode.COLLECT))
    assert caught.value.clause == clause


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
