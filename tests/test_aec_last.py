"""What an AEC env's ``last()`` gives, checked as an AEC loop reads it.

The adapter reads ``observe()`` and the env's dicts, but every PettingZoo AEC loop unpacks
``obs, reward, termination, truncation, info = env.last()``: when validating, the adapter calls
``last()`` on every turn and checks its observation (SP-1), flags (API-5) and info (API-4), like
its length (API-1) and reward (TC-5). The corpus mutant ``LastObservationFloat64`` proves the
check's path through the CLI.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
from corpus import ReferenceAecEnv
from gymnasium import spaces
from pettingzoo.classic import tictactoe_v3

from marlspec import RandomAgent, Trainer
from marlspec.errors import ContractViolation


def _clauses(env: Any) -> set[str]:
    with Trainer(env, RandomAgent(seed=0), validation="collect") as trainer:
        summary = trainer.run(episodes=2, seed=0, raise_on_failure=False)
    return {f.clause for f in summary.findings}


class WrongShapeInLast(ReferenceAecEnv):
    def last(self, observe: bool = True) -> Any:
        _obs, reward, term, trunc, info = super().last(observe)
        return np.zeros(5), reward, term, trunc, info


class IntFlagsInLast(ReferenceAecEnv):
    def last(self, observe: bool = True) -> Any:
        obs, reward, term, trunc, info = super().last(observe)
        return obs, reward, int(term), int(trunc), info


class NoInfoInLast(ReferenceAecEnv):
    def last(self, observe: bool = True) -> Any:
        obs, reward, term, trunc, _info = super().last(observe)
        return obs, reward, term, trunc, None


def test_an_observation_from_last_outside_the_space_fails_sp1() -> None:
    # a red team's last() gave np.zeros(5) (float64, shape (5,)) for a (3,) float32 Box,
    # while observe() was right: certified with --strict (last() was checked for its length
    # and its reward only)
    assert _clauses(WrongShapeInLast) == {"SP-1"}


def test_integer_flags_from_last_fail_api5() -> None:
    assert _clauses(IntFlagsInLast) == {"API-5"}


def test_an_info_from_last_that_is_not_a_dict_fails_api4() -> None:
    assert _clauses(NoInfoInLast) == {"API-4"}


def test_the_strict_trainer_stops_at_the_first_turn_whose_last_is_wrong() -> None:
    with (
        Trainer(WrongShapeInLast, RandomAgent(seed=0)) as trainer,
        pytest.raises(ContractViolation) as caught,
    ):
        trainer.run(episodes=1, seed=0)
    assert caught.value.clause == "SP-1"
    assert "in last()" in caught.value.findings[0].message


class FreshNoiseOnObserve(ReferenceAecEnv):
    """Correct: each observe() draws new noise, so last()'s observation (its own observe()
    call) differs from the adapter's, but both are in the space."""

    def observe(self, agent: str) -> np.ndarray:
        seen = super().observe(agent)
        seen[2] = self.rng.uniform(-1, 1)
        return seen


class AsksLastWithoutObserving(ReferenceAecEnv):
    """Correct: it calls its own last(observe=False) (no observation: None) on every turn."""

    def step(self, action: Any) -> None:
        super().step(action)
        if self.agents:
            assert self.last(observe=False)[0] is None


class SequenceAsAList(ReferenceAecEnv):
    """Correct as its parallel form is: a Sequence observation given as a fresh list by
    observe() and last() alike (gymnasium's contains takes a tuple; the validator judges the
    frozen copy, a tuple). last()'s was tested raw: SP-1 "last() must give the observation
    observe() gives", though it did."""

    @functools.cache  # noqa: B019 - one space per agent, as the env's life
    def observation_space(self, agent: str) -> Any:
        return spaces.Sequence(spaces.Discrete(100))

    def observe(self, agent: str) -> Any:
        return list(range(self.turns % 3))


@pytest.mark.parametrize(
    "env", [ReferenceAecEnv, FreshNoiseOnObserve, AsksLastWithoutObserving, SequenceAsAList]
)
def test_correct_last_values_are_no_finding(env: Any) -> None:
    assert _clauses(env) == set()


def test_a_dict_observation_from_last_is_judged_as_observe_gives_it() -> None:
    # tictactoe's observation is a dict with an action mask: last() builds a new one per call
    with Trainer(tictactoe_v3.env(), RandomAgent(seed=1)) as trainer:  # strict
        summary = trainer.run(episodes=3, seed=0)
    assert summary.findings == ()
