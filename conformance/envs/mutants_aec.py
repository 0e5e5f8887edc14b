"""Single-bug mutants of ``ReferenceAecEnv``: each must fail with exactly its ``CLAUSE``.

These cover what only an AEC env can get wrong (whose turn it is, the dead-step protocol, the
per-agent dicts kept as attributes) and a few clauses again through the AEC adapter.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from reference_aec import ReferenceAecEnv


class TurnMovesOnObserve(ReferenceAecEnv):
    """TC-1: observe() has a side effect: it moves agent_selection to the next agent, so the
    action of the agent that was on turn reaches step() when another agent is on turn."""

    CLAUSE = "TC-1"

    def observe(self, agent):
        seen = super().observe(agent)
        if self.agent_selection == agent and not self.terminations.get(agent):
            self.agent_selection = self.next_agent(agent) or agent
        return seen


class RewardsList(ReferenceAecEnv):
    """API-1: env.rewards becomes a list after a step."""

    CLAUSE = "API-1"

    def step(self, action):
        super().step(action)
        self.rewards = list(self.rewards.values())


class EndlessDeadSteps(ReferenceAecEnv):
    """API-2: a dead step does not remove the done agent, so its dead steps never end."""

    CLAUSE = "API-2"

    def _was_dead_step(self, action):
        self._clear_rewards()


class ShortLast(ReferenceAecEnv):
    """API-1: last() drops the info, so every AEC loop's ``obs, r, term, trunc, info =
    env.last()`` breaks on it (the adapter reads the dicts and never calls last() to run)."""

    CLAUSE = "API-1"

    def last(self, observe=True):
        return super().last(observe)[:4]


class NoInfoForTurn(ReferenceAecEnv):
    """API-3: env.infos loses the entry of the agent on turn after the first step."""

    CLAUSE = "API-3"

    def step(self, action):
        super().step(action)
        self.infos.pop(self.agent_selection, None)


class StrangerInfo(ReferenceAecEnv):
    """API-6 (SHOULD): a shared "__all__" entry in env.infos."""

    CLAUSE = "API-6"

    def step(self, action):
        super().step(action)
        self.infos["__all__"] = {}


class Float64Observation(ReferenceAecEnv):
    """SP-1: observe() returns float64 for a float32 space."""

    CLAUSE = "SP-1"

    def observe(self, agent):
        return super().observe(agent).astype(np.float64)


class ReusesObservation(ReferenceAecEnv):
    """TC-7: observe() returns one array per agent, rewritten in place on every call."""

    CLAUSE = "TC-7"

    def reset(self, seed=None, options=None):
        self.buffers: dict[str, np.ndarray] = {}
        super().reset(seed, options)

    def observe(self, agent):
        fresh = super().observe(agent)
        buf = self.buffers.setdefault(agent, fresh)
        buf[:] = fresh
        return buf


class LeavesWithoutFlag(ReferenceAecEnv):
    """TC-3: agent_2 vanishes from env.agents on the turn it should terminate, its flags left
    false (its reward, flags and info stay in the dicts, so the outcome has no other hole)."""

    CLAUSE = "TC-3"

    def step(self, action):
        agent = self.agent_selection
        super().step(action)
        if agent == "agent_2" and agent in self.agents and self.terminations[agent]:
            self.terminations[agent] = False
            self.agents.remove(agent)
            if self.agent_selection == agent:  # its dead step is next: skip it, it is gone
                self.agent_selection = self._skip_agent_selection or self.agents[0]
                self._skip_agent_selection = None


class StepsQuietlyBeforeReset(ReferenceAecEnv):
    """API-7 (SHOULD): step() before reset() does nothing instead of raising."""

    CLAUSE = "API-7"

    def step(self, action):
        if not self.started:
            return
        super().step(action)


AEC_MUTANTS: tuple[type[Any], ...] = (
    TurnMovesOnObserve, RewardsList, ShortLast, EndlessDeadSteps, NoInfoForTurn, StrangerInfo,
    Float64Observation, ReusesObservation, LeavesWithoutFlag, StepsQuietlyBeforeReset,
)


class InfoAfterDeadStep(ReferenceAecEnv):
    """API-8: env.infos keeps an entry for agent_2 after its dead step removed it."""

    CLAUSE = "API-8"

    def step(self, action):
        super().step(action)
        if self.started and "agent_2" not in self.agents and self.agents:
            self.infos["agent_2"] = {}


class WaitingPlayerNan(ReferenceAecEnv):
    """TC-5: agent_1's first turn gives the waiting player, agent_2, a NaN reward in env.rewards
    ("the opponent's penalty" computed as 0/0); the acting agent's reward is finite. It is set
    after the turn's rewards were accumulated, so last() stays finite: only the step's rewards
    carry it (TC-5 once checked the acting agent's reward alone)."""

    CLAUSE = "TC-5"

    def step(self, action):
        agent = self.agent_selection
        super().step(action)
        if agent == "agent_1" and self.turns == 2 and "agent_2" in self.rewards:
            self.rewards["agent_2"] = math.nan


class CumulativeNan(ReferenceAecEnv):
    """TC-5: env.rewards stay finite, but the cumulative reward last() hands agent_2 on its turn
    (its _cumulative_rewards, what a PettingZoo AEC loop learns from) is NaN once agent_1 has
    played (a running mean over a turn count not yet counted)."""

    CLAUSE = "TC-5"

    def _accumulate_rewards(self):
        super()._accumulate_rewards()
        if self.own_turns.get("agent_1", 0) >= 1 and "agent_2" in self._cumulative_rewards:
            self._cumulative_rewards["agent_2"] = math.nan


class LastObservationFloat64(ReferenceAecEnv):
    """SP-1: last(), what every AEC loop reads, gives the observation as float64 (the observe()
    the adapter reads gives the space's float32): an AEC loop learns from observations outside
    the space (last() was checked for its length and reward only)."""

    CLAUSE = "SP-1"

    def last(self, observe=True):
        obs, reward, term, trunc, info = super().last(observe)
        return (None if obs is None else obs.astype(np.float64)), reward, term, trunc, info
