"""The per-step guards fused: one pass over the agents proves a step clean, or hands it over.

:class:`StepChecks` is what the trainer attaches in place of a :class:`TransitionValidator` and
a :class:`SpaceValidator` (it holds one of each, with their state). For every ``StepData`` it
runs a :class:`StepPlan`, compiled once per agent set (the ids of ``data.agents``, with their
spaces), that decides whether either validator could find anything:

* one loop over the agents: TC-2 (every part present: a missing key ends the loop), TC-5 (a
  finite float reward; the rewards of agents not acting, when the step carries any, in a loop of
  their own), TC-3 (done exactly when it leaves), SP-4 (the action in its space) and
  SP-1 (the next observation in its space); TC-1 is the loop's keys plus the action count;
* TC-4 by identity (the trainer hands the previous ``next_observations`` object itself);
* after that, SP-2/SP-5: the env's spaces asked once per step, each answer the very object
  first seen (and, when due, those objects compared with their copies as first seen: the space
  validator's own ``in_place_findings``); SP-3: the state of the first state's shape and dtype,
  in the state space.

A step that passes is clean by construction of every test (each is the validator's own
condition, or a stricter one); the plan only keeps the validators' state as they would
(``TransitionValidator``'s last step, ``SpaceValidator``'s state shape through SP-3). The plan
reads only mappings that are exactly ``dict`` or ``ReadOnlyDict`` (a subscript of any other
mapping could have effects: a ``defaultdict`` would add the key). Anything else, or any value of
a type the plan has no exact test for, goes to the validators themselves, both in full, in
their order, so the findings, their clause IDs, messages and order, what strict mode raises and
when the env's spaces are asked are exactly theirs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.records import ResetData, StepData
from marlspec.trainer.hooks import Callback

from .findings import Finding, FindingLog
from .snapshot import SNAPSHOT_EVERY
from .spaces import SpaceValidator, _SpaceSource, membership, space_answers
from .transitions import TransitionValidator

__all__ = ["StepChecks", "StepPlan"]

_FLOATS = frozenset({float, np.float64, np.float32})
_INTS = frozenset({int, np.int64, np.int32})
_INT_LIMIT = 2**1000  # ints beyond float range make math.isfinite raise: the validator decides
_MAX_PLANS = 1024
_PLAIN = frozenset({dict, ReadOnlyDict})  # subscripts without effects (no __missing__)
_ndarray = np.ndarray
_PERIOD_END = SNAPSHOT_EVERY - 1  # the step of a period at which spaces are compared (SP-2)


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

    __slots__ = ("agents", "current", "need", "rows", "spaces")

    def __init__(self, agents: tuple[str, ...], spec: EnvSpec, current: EnvSpec) -> None:
        self.agents = agents
        self.current = current
        self.need = frozenset(agents)
        # per agent: its id, the membership tests of its action and observation space (None:
        # no space to check against)
        self.rows = tuple(
            (
                agent,
                _test(spec.action_spaces.get(agent)),
                _test(spec.observation_spaces.get(agent)),
            )
            for agent in agents
        )
        # per agent, the space objects the env must answer with (SP-2/5)
        self.spaces = tuple(
            (current.observation_spaces.get(agent), current.action_spaces.get(agent))
            for agent in agents
        )

    def clean(self, data: StepData, last: StepData | None, validator: SpaceValidator) -> bool:
        """TC-1 to TC-5, SP-4 and SP-1: whether the validators would find nothing here
        (``last``: the transition validator's last step; ``validator`` tests the observations
        of agents that are not in ``data.agents``)."""
        actions, rewards, terms = data.actions, data.rewards, data.terminations
        truncs, infos, next_obs = data.truncations, data.infos, data.next_observations
        if (
            not (
                type(actions) is type(rewards) is type(terms) is type(truncs) is ReadOnlyDict
                and type(infos) is type(next_obs) is ReadOnlyDict
            )
            and not {
                type(actions),
                type(rewards),
                type(terms),
                type(truncs),
                type(infos),
                type(next_obs),
            }
            <= _PLAIN
        ):
            return False
        agents = self.agents
        if len(actions) != len(agents):  # with every agent's action: exactly the agents (TC-1)
            return False
        every_obs = len(next_obs) == len(agents)  # then its keys are exactly the agents
        if not every_obs and not next_obs.keys() >= self.need:
            return False
        next_agents = data.next_agents
        live = self.need if next_agents == agents else frozenset(next_agents)
        try:
            for agent, act_in, obs_in in self.rows:
                reward = rewards[agent]
                # TC-5: a float is finite when r - r is 0.0 (inf and NaN give NaN)
                if not (reward - reward == 0.0 if type(reward) is float else _finite(reward)):
                    return False
                # TC-3: an agent is done exactly when it is no longer live
                done: Any = terms[agent] or truncs[agent]  # np.bool_ too (API-5)
                if done is not True and done is not False:  # a bool is one of two objects
                    done = bool(done)
                if done is (agent in live):
                    return False
                action = actions[agent]
                if agent not in infos:
                    return False
                if act_in is not None and not act_in(action):
                    return False
                if every_obs:
                    observation = next_obs[agent]
                    if obs_in is not None and not obs_in(observation):
                        return False
        except KeyError:  # a part missing for an agent (TC-1, TC-2)
            return False
        if len(rewards) != len(agents):  # rewards of other agents too (an AEC env's waiting
            # player): TC-5 for every reward the step carries
            for reward in rewards.values():
                if not (reward - reward == 0.0 if type(reward) is float else _finite(reward)):
                    return False
        if not every_obs and validator.observation_findings(next_obs):
            return False
        if last is None or last.step + 1 != data.step:
            return True
        before, now = last.next_observations, data.observations
        if now is before:  # the trainer hands the same object on: continuity by identity
            return True
        return all(agent not in before or before[agent] is now.get(agent) for agent in agents)

    def stable(self, answers: list[tuple[Any, Any]]) -> bool:
        """SP-2 and SP-5: every answer is the very object the env answered first."""
        for (obs_now, act_now), (obs_was, act_was) in zip(answers, self.spaces, strict=True):
            if obs_now is not obs_was or act_now is not act_was:
                return False
        return True

    def ask(
        self, observation_space: Callable[[str], Any], action_space: Callable[[str], Any]
    ) -> list[tuple[Any, Any]] | None:
        """SP-2 and SP-5 asked now, in :func:`space_answers`' order (each agent's observation
        space, then its action space) and each once: ``None`` when every answer is the very
        object the env answered first (:meth:`stable`, without building the answers), else
        every answer of this step, for the validator."""
        for agent, (obs_was, act_was) in zip(self.agents, self.spaces, strict=True):
            obs_now = observation_space(agent)
            act_now = action_space(agent)
            if obs_now is not obs_was or act_now is not act_was:
                at = self.agents.index(agent)  # the ids are distinct (plans refuse repeats)
                answers = [*self.spaces[:at], (obs_now, act_now)]  # those before: as first seen
                answers += [(observation_space(a), action_space(a)) for a in self.agents[at + 1 :]]
                return answers
        return None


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
        self._recent: StepPlan | None = None  # the plan of the last step
        self._state_in = _test(spec.state_space)
        # the source's own way to name its space methods (the trainer's view of the env it
        # holds now: CurrentEnv.space_methods), resolved once; else space_answers asks it
        self._methods: Callable[[], tuple[Callable[[str], Any], Callable[[str], Any]]] | None = (
            getattr(env, "space_methods", None)
        )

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
        plan = self._recent  # the same agents, the same env: the same plan (no lookup)
        if (
            plan is None
            or plan.current is not getattr(space_checks.env, "spec", None)
            or type(agents) is not tuple
            or (agents is not plan.agents and agents != plan.agents)
        ):
            plan = self._recent = self._plan(agents, space_checks.current() or space_checks.spec)
        if plan is None or not plan.clean(data, transitions._last, space_checks):
            transitions.after_step(data)  # its findings (strict: it raises here)
            space_checks.check_step(data)
            return
        transitions._last = data  # what the validator keeps of a clean step
        methods = self._methods  # SP-2: asked once per step (as space_answers asks)
        if methods is not None:
            changed = plan.ask(*methods())
            if changed is not None:
                space_checks.check_step(data, changed)
                return
        else:
            answers = space_answers(space_checks.env, agents)
            if not plan.stable(answers):
                space_checks.check_step(data, answers)
                return
        # SP-2 for spaces edited in place, at the steps it is due (the test of in_place_due)
        found: list[Finding] | tuple[()] = (
            space_checks.in_place_findings(data)
            if not data.next_agents or data.step % SNAPSHOT_EVERY == _PERIOD_END
            else ()
        )
        state = data.next_state
        if state is not None:
            shape = space_checks._state_shape  # SP-3 of a state like the first: nothing to say
            state_in = self._state_in
            if not (
                type(state) is _ndarray
                and shape is not None
                and state.shape == shape[0]
                and state.dtype is shape[1]
                and (state_in is None or state_in(state))
            ):
                found = [*found, *space_checks.state_findings(state)]
        if found:
            space_checks.log.report(replace(f, episode=data.episode, step=data.step) for f in found)
