"""The per-step guards fused: one pass over the agents proves a step clean, or hands it over.

:class:`StepChecks` is what the trainer attaches in place of a :class:`TransitionValidator` and
a :class:`SpaceValidator` (it holds one of each, with their state). For every ``StepData`` it
runs a :class:`StepPlan`, compiled once per agent set (the ids of ``data.agents``, with their
spaces), that decides in one loop over the agents whether either validator could find anything:

* the key sets of TC-1 and TC-2 as C-level set comparisons;
* per agent TC-5 (a finite float reward), TC-3 (done exactly when it leaves), SP-4 (the action
  in its space) and SP-1 (the next observation in its space);
* TC-4 by identity (the trainer hands the previous ``next_observations`` object itself);
* SP-2/SP-5: the env's spaces asked once per step, each answer the very object first seen.

A step that passes is clean by construction of every test (each is the validator's own
condition, or a stricter one); the plan only keeps the validators' state as they would
(``TransitionValidator``'s last step, ``SpaceValidator``'s state shape through SP-3, which it
always runs). Anything else, or any value of a type the plan has no exact test for, goes to the
validators themselves, with the SP-2 answers already asked, so the findings, their clause IDs,
messages and order, and what strict mode raises, are exactly theirs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import ResetData, StepData
from marlspec.trainer.hooks import Callback

from .findings import FindingLog
from .spaces import SpaceValidator, _SpaceSource, membership, space_answers
from .transitions import TransitionValidator

__all__ = ["StepChecks", "StepPlan"]

_FLOATS = frozenset({float, np.float64, np.float32})
_INTS = frozenset({int, np.int64, np.int32})
_INT_LIMIT = 2**1000  # ints beyond float range make math.isfinite raise: the validator decides
_MAX_PLANS = 1024


def _finite(reward: Any) -> bool:
    """Whether TC-5 certainly has nothing to say about ``reward`` (exact types only)."""
    kind = type(reward)
    if kind in _FLOATS:
        return math.isfinite(reward)
    return kind in _INTS and -_INT_LIMIT < reward < _INT_LIMIT


def _test(space: Any) -> Callable[[Any], bool] | None:
    return None if space is None else membership(space)


class StepPlan:
    """The checks of one agent set, compiled once.

    Args:
        agents: the ids of ``StepData.agents``.
        spec: the spaces the validators check against (the env's first answers).
        current: the spec of the env instance asked now (SP-5 compares with its objects).
    """

    __slots__ = ("agents", "current", "need", "rows")

    def __init__(self, agents: tuple[str, ...], spec: EnvSpec, current: EnvSpec) -> None:
        self.agents = agents
        self.current = current
        self.need = frozenset(agents)
        # per agent: its id, the membership tests of its action and observation space (None:
        # no space to check against), and the space objects the env must answer with (SP-2/5)
        self.rows = tuple(
            (
                agent,
                _test(spec.action_spaces.get(agent)),
                _test(spec.observation_spaces.get(agent)),
                current.observation_spaces.get(agent),
                current.action_spaces.get(agent),
            )
            for agent in agents
        )

    def keys_clean(self, data: StepData) -> bool:
        """TC-1 and TC-2: an action and every outcome part for each agent, and no other action."""
        need = self.need
        return bool(
            data.actions.keys() == need
            and data.rewards.keys() >= need
            and data.terminations.keys() >= need
            and data.truncations.keys() >= need
            and data.infos.keys() >= need
            and data.next_observations.keys() >= need
        )

    def transition_clean(self, data: StepData, last: StepData | None) -> bool:
        """TC-3, TC-4, TC-5 (keys already clean)."""
        rewards, terms, truncs = data.rewards, data.terminations, data.truncations
        next_agents = data.next_agents
        # TC-3: an agent is done exactly when it is no longer live
        live = self.need if next_agents == self.agents else frozenset(next_agents)
        for agent in self.agents:
            reward = rewards[agent]
            if not (reward - reward == 0.0 if type(reward) is float else _finite(reward)):
                return False  # a float is finite when r - r is 0.0 (inf and NaN give NaN)
            if bool(terms[agent] or truncs[agent]) is (agent in live):
                return False
        if last is None or last.step + 1 != data.step:
            return True
        before, now = last.next_observations, data.observations
        if now is before:  # the trainer hands the same object on: continuity by identity
            return True
        return all(agent not in before or before[agent] is now.get(agent) for agent in self.agents)

    def spaces_clean(
        self, data: StepData, answers: list[tuple[Any, Any]], validator: SpaceValidator
    ) -> bool:
        """SP-2 (same objects), SP-4 and SP-1 (keys already clean)."""
        actions, next_obs = data.actions, data.next_observations
        every_obs = len(next_obs) == len(self.rows)  # then its keys are exactly the agents
        for (agent, act_in, obs_in, obs_was, act_was), (obs_now, act_now) in zip(
            self.rows, answers, strict=True
        ):
            if obs_now is not obs_was or act_now is not act_was:
                return False
            if act_in is not None and not act_in(actions[agent]):
                return False
            if every_obs and obs_in is not None and not obs_in(next_obs[agent]):
                return False
        return every_obs or not validator.observation_findings(next_obs)


class StepChecks(Callback):
    """The transition and space validators as one guard, with a compiled plan per agent set.

    Args:
        log: where findings go.
        spec: the spaces read when the env was adapted.
        env: asked for its spaces at every reset and step (SP-2).
    """

    reads = TransitionValidator.reads | SpaceValidator.reads

    def __init__(self, log: FindingLog, spec: EnvSpec, env: _SpaceSource) -> None:
        self.transitions = TransitionValidator(log)
        self.spaces = SpaceValidator(log, spec, env)
        self._plans: dict[tuple[str, ...], StepPlan] = {}

    def on_reset(self, data: ResetData) -> None:
        self.transitions.on_reset(data)
        self.spaces.on_reset(data)

    def _plan(self, agents: tuple[str, ...], current: EnvSpec) -> StepPlan | None:
        if type(agents) is not tuple:  # StepData built elsewhere: left to the validators
            return None
        plan = self._plans.get(agents)
        if plan is not None and plan.current is current:
            return plan
        if len(self._plans) >= _MAX_PLANS:
            self._plans.clear()
        if len(set(agents)) != len(agents):  # repeated ids (TC-1 counts them): never planned
            return None
        plan = self._plans[agents] = StepPlan(agents, self.spaces.spec, current)
        return plan

    def after_step(self, data: StepData) -> None:
        transitions, space_checks = self.transitions, self.spaces
        agents = data.agents
        plan = self._plan(agents, space_checks.current() or space_checks.spec)
        if plan is None or not plan.keys_clean(data):
            transitions.after_step(data)  # its findings (strict: it raises here)
            space_checks.check_step(data)
            return
        if plan.transition_clean(data, transitions._last):  # the plan keeps its state
            transitions._last = data
        else:
            transitions.after_step(data)
        answers = space_answers(space_checks.env, agents)  # SP-2: asked once per step
        if not plan.spaces_clean(data, answers, space_checks):
            space_checks.check_step(data, answers)
            return
        found = space_checks.state_findings(data.next_state)
        if found:
            space_checks.log.report(replace(f, episode=data.episode, step=data.step) for f in found)
