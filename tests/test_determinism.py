"""DET clauses: the same seed and actions reproduce whole episodes."""

from __future__ import annotations

import random

import numpy as np
import pytest
from corpus import ReferenceEnv, mutants
from pettingzoo.classic import tictactoe_v3

from marlspec import RandomAgent
from marlspec.checks import check_determinism, holds_random_generator
from marlspec.envs.rendezvous import RendezvousEnv


def agent():
    return RandomAgent(seed=3)


@pytest.mark.parametrize("env", [ReferenceEnv, RendezvousEnv])
def test_seeded_envs_are_deterministic(env):
    assert check_determinism(env, agent, seed=11, episodes=2) == []


@pytest.mark.parametrize("mutant", mutants.DET_MUTANTS, ids=lambda m: m.CLAUSE)
def test_each_det_mutant_fails_with_its_clause(mutant):
    found = check_determinism(mutant, agent, seed=11, episodes=2)
    assert found[0].clause == mutant.CLAUSE  # an unseeded env breaks DET-2 as well


def test_a_difference_is_located_at_its_episode_and_step():
    finding = check_determinism(mutants.Unseeded, agent, seed=1, episodes=1)[0]
    assert (finding.episode, finding.step) == (0, None)
    assert "reset observations" in finding.message


def test_a_game_with_nothing_random_is_not_warned_that_its_seeds_do_not_matter():
    assert check_determinism(tictactoe_v3.env, agent, seed=11, episodes=2) == []


def test_an_env_whose_seeds_change_its_episodes_is_not_searched_for_a_generator():
    asked = []
    found = check_determinism(
        ReferenceEnv, agent, seed=11, episodes=1, holds_generator=asked.append
    )
    assert found == []
    assert asked == []


class Holder:
    def __init__(self, value):
        self.value = value


class LazyGenerator:
    @property
    def np_random(self):  # as Gymnasium's: builds a generator when first read
        return np.random.default_rng()


@pytest.mark.parametrize(
    "rng", [np.random.default_rng(0), np.random.RandomState(0), random.Random(0)], ids=type
)
def test_a_generator_is_found_in_attributes_and_containers_three_levels_deep(rng):
    assert holds_random_generator(Holder(rng))
    assert holds_random_generator(Holder(Holder(Holder(rng))))
    assert holds_random_generator(Holder([{"k": rng}]))  # a list and a dict are levels too
    assert not holds_random_generator(Holder(Holder(Holder(Holder(rng)))))


def test_the_search_starts_at_unwrapped_and_calls_no_property():
    assert holds_random_generator(ReferenceEnv())
    assert not holds_random_generator(tictactoe_v3.env())  # wrappers around a board game
    assert not holds_random_generator(LazyGenerator())
    assert not holds_random_generator(Holder([Holder, np, np.zeros(3)]))
