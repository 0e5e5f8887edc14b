"""DET clauses: the same seed and actions reproduce whole episodes."""

from __future__ import annotations

import pytest
from corpus import ReferenceEnv, mutants

from marlspec import RandomAgent
from marlspec.checks import check_determinism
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
