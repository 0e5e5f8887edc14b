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


# -- seed 0, and state that cycles over resets (DET-2) ------------------------------------


class TurnRotates(ReferenceEnv):
    """Whose turn comes first moves on at every reset, among ``period`` turns (a count kept on
    the instance, whatever the seed)."""

    period = 2

    def __init__(self):
        super().__init__()
        self.first = 0

    def reset(self, seed=None, options=None):
        self.first = (self.first + 1) % self.period
        return super().reset(seed, options)

    def observe(self, agent):
        obs = super().observe(agent)
        obs[1] = (self.possible_agents.index(agent) + self.first) % 3
        return obs


class TurnRotatesAmongThree(TurnRotates):
    period = 3


class RefusesSeedZero(ReferenceEnv):
    def reset(self, seed=None, options=None):
        if seed == 0:
            raise ValueError("seed 0 is not a seed")
        return super().reset(seed, options)


def test_a_reset_that_takes_seed_0_for_no_seed_fails_det_2_under_any_run_seed():
    """``if seed:`` skips seed 0; the runs with the script's seed (11 here) never used it."""
    found = check_determinism(mutants.IgnoresSeedZero, agent, seed=11, episodes=2)
    assert [f.clause for f in found] == ["DET-2"]


@pytest.mark.parametrize(
    ("env", "episodes"),
    [(TurnRotates, 2), (TurnRotates, 4), (TurnRotatesAmongThree, 3), (TurnRotatesAmongThree, 6)],
    ids=["period-2-of-2", "period-2-of-4", "period-3-of-3", "period-3-of-6"],
)
def test_state_that_cycles_over_resets_fails_det_2_when_its_period_divides_the_episodes(
    env, episodes
):
    """Instance B's second run comes ``episodes`` resets after its first: a cycle whose period
    divides it repeats there, and shows between two consecutive resets with seed 0."""
    found = check_determinism(env, agent, seed=11, episodes=episodes)
    assert [f.clause for f in found] == ["DET-2"]


def test_a_run_with_seed_0_that_raises_leaves_det_2_unjudged_not_passed():
    unjudged: dict[str, str] = {}
    assert check_determinism(RefusesSeedZero, agent, seed=11, episodes=2, unjudged=unjudged) == []
    assert set(unjudged) == {"DET-2"}
