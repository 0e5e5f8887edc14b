"""Adapter for PettingZoo ``AECEnv``: one trainer step is one turn.

The active set is the agent on turn. A done agent's dead step (PettingZoo's protocol: it must
step with ``None`` before it leaves) is taken by the adapter itself, so the trainer never asks an
agent to act for a finished agent. A step's outcome holds the rewards, terminations and
truncations the turn produced for every agent (the waiting player can be rewarded too), the
acting agent's next observation, and the observation and info of the agent that acts next.

When validating (a probe is attached), the adapter also calls ``env.last()`` on every turn, as
every AEC loop does, and checks its shape (API-1), its observation (SP-1), reward (TC-5), flags
(API-5) and info (API-4): the adapter hands on ``observe()``, the turn's ``env.rewards`` and the
env's dicts, but a PettingZoo loop learns from what ``last()`` gives (the reward is the agent's
``_cumulative_rewards``), and the two can differ. Without validation ``last()`` is never called.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding, FindingLog, brief
from marlspec.checks.spaces import describe_mismatch, membership
from marlspec.checks.transitions import reward_findings
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.extras import EMPTY_EXTRAS
from marlspec.contracts.frozen import ReadOnlyDict, freeze_infos, freeze_mapping
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import AgentId

from .base import (
    AdapterBase,
    IntegrityProbe,
    ResetOutcome,
    StepOutcome,
    check_flags,
    check_infos,
    collect_extras,
    offers_state,
    possible_agents,
    read_state,
    refuse_listed_twice,
    report_departed,
    require_dict,
    strangers,
    violation,
)

__all__ = ["AecAdapter"]

_LAST_REWARD = " from last() (its _cumulative_rewards: what an AEC loop learns from)"
"""Where a TC-5 finding about the reward of ``env.last()`` says it was read (after the agent)."""

_MAX_DEAD_STEPS = 10_000


class AecAdapter(AdapterBase):
    """A PettingZoo ``AECEnv`` seen through the parallel-shaped face."""

    kind = "aec"

    def __init__(self, env: Any, log: FindingLog, probe: IntegrityProbe | None = None) -> None:
        self._env = env
        self.space_source = env
        """Whose ``observation_space(agent)`` and ``action_space(agent)`` answer (what the two
        methods below forward to): the validators ask it directly at every step (SP-2)."""
        self._log = log
        self._probe = probe
        self._possible = possible_agents(env)
        self._possible_set = frozenset(self._possible)
        self._members: set[AgentId] = set()
        """Agents that were in ``env.agents`` at some point of this episode."""
        self._gone: set[AgentId] = set()
        """Agents that were in ``env.agents`` this episode and are no longer (API-8)."""
        self._listed: list[AgentId] = []
        """``env.agents`` as last checked for ids listed twice (API-2: again when it changes)."""
        self._spec = EnvSpec(
            possible_agents=self._possible,
            observation_spaces=ReadOnlyDict({a: env.observation_space(a) for a in self._possible}),
            action_spaces=ReadOnlyDict({a: env.action_space(a) for a in self._possible}),
            has_state=offers_state(env),
            state_space=getattr(env, "state_space", None),
            kind=self.kind,
        )

    @property
    def spec(self) -> EnvSpec:
        return self._spec

    @property
    def raw(self) -> Any:
        return self._env

    def observation_space(self, agent: AgentId) -> Any:
        return self._env.observation_space(agent)

    def action_space(self, agent: AgentId) -> Any:
        return self._env.action_space(agent)

    def _dicts(
        self,
    ) -> tuple[Mapping[Any, Any], Mapping[Any, Any], Mapping[Any, Any], Mapping[Any, Any]]:
        env = self._env
        rewards = require_dict(getattr(env, "rewards", None), "env.rewards")
        terms = require_dict(getattr(env, "terminations", None), "env.terminations")
        truncs = require_dict(getattr(env, "truncations", None), "env.truncations")
        infos = require_dict(getattr(env, "infos", None), "env.infos")
        check_flags(terms, "terminations")
        check_flags(truncs, "truncations")
        check_infos(infos)
        return rewards, terms, truncs, infos

    def _live(self, terms: Mapping[Any, Any], truncs: Mapping[Any, Any]) -> tuple[AgentId, ...]:
        agents = self._env.agents
        # changed (any other type than a list: every time): no id listed twice (API-2)
        if type(agents) is not list or agents != self._listed:
            listed = list(agents)
            refuse_listed_twice(listed, "env.agents (each live agent once)")
            self._listed = listed
        live = []
        for agent in agents:
            if agent not in self._possible_set:
                raise violation(
                    "API-2", f"agent {agent!r} is live but not in possible_agents", agent
                )
            if not (terms.get(agent) or truncs.get(agent)):
                live.append(agent)
        return tuple(live)

    def _take_dead_steps(self) -> None:
        env = self._env
        for _ in range(_MAX_DEAD_STEPS):
            if not env.agents:
                return
            agent = env.agent_selection
            if not (env.terminations.get(agent) or env.truncations.get(agent)):
                return
            env.step(None)
        raise violation(
            "API-2", f"the env still had done agents after {_MAX_DEAD_STEPS} dead steps"
        )

    def _next_turn(self) -> tuple[tuple[AgentId, ...], dict[Any, Any], dict[Any, Any]]:
        """Who acts next, with their observation and info (empty when the episode is over)."""
        env = self._env
        if not env.agents:
            return (), {}, {}
        agent = env.agent_selection
        infos = require_dict(getattr(env, "infos", None), "env.infos")
        if agent not in infos:
            raise violation("API-3", f"no info for the agent on turn {agent!r}", agent)
        if self._probe is None:
            return (agent,), {agent: env.observe(agent)}, {agent: infos[agent]}
        last = _check_last(env, agent)  # validating: what an AEC loop unpacks from last()
        obs = env.observe(agent)
        found = _last_findings(last, agent, obs, self._spec.observation_spaces.get(agent))
        if found:
            self._log.report(found)
        return (agent,), {agent: obs}, {agent: infos[agent]}

    def _state(self) -> Any:
        if not self._spec.has_state or Needs.STATE not in self._needs:
            return None
        return read_state(self._env)[1]

    def _extras(self) -> Any:
        return collect_extras(self._env) if Needs.EXTRAS in self._needs else EMPTY_EXTRAS

    def _freeze_obs(self, obs: dict[Any, Any]) -> Mapping[Any, Any]:
        keep = Needs.OBSERVATIONS in self._needs or self._probe is not None
        return freeze_mapping(obs) if keep else obs

    def _freeze_infos(self, infos: dict[Any, Any]) -> Mapping[Any, Any]:
        return freeze_infos(infos) if Needs.INFOS in self._needs else infos

    def reset(self, seed: int | None, options: Mapping[str, Any] | None) -> ResetOutcome:
        self._env.reset(seed=seed, options=None if options is None else dict(options))
        self._members = set(self._env.agents)
        self._gone = set()
        _, terms, truncs, _ = self._dicts()
        live = self._live(terms, truncs)
        active, obs, turn_infos = self._next_turn()
        frozen_obs = self._freeze_obs(obs)
        if self._probe is not None:
            self._probe.reset()
            self._probe.received(obs, frozen_obs)
        return ResetOutcome(
            frozen_obs,
            self._freeze_infos(turn_infos),
            live,
            active,
            self._state(),
            self._extras(),
        )

    def step(
        self, actions: Mapping[AgentId, Any], frozen: Mapping[AgentId, Any] | None = None
    ) -> StepOutcome:
        env = self._env
        acting = env.agent_selection
        if set(actions) != {acting}:
            raise violation(
                "TC-1",
                f"an AEC step takes the action of the agent on turn "
                f"({acting!r}) only, got {sorted(map(str, actions))}",
            )
        sent = self._probe.send(actions, frozen) if self._probe is not None else dict(actions)
        env.step(sent[acting])
        rewards, terms, truncs, infos = self._dicts()
        if self._gone:
            report_departed(
                self._log,
                self._gone,
                "after step(), the env's",
                {"rewards": rewards, "terminations": terms, "truncations": truncs, "infos": infos},
            )
        rewards, terms, truncs, infos = dict(rewards), dict(terms), dict(truncs), dict(infos)
        if acting not in env.agents and terms.get(acting) is False and truncs.get(acting) is False:
            raise violation(
                "TC-3",
                f"{acting!r} left env.agents after its turn with neither its termination nor its "
                "truncation flag set; an agent leaves by a dead step after a flag",
                acting,
            )
        obs = {acting: env.observe(acting)} if acting in env.agents else {}
        extra = strangers(self._possible_set, rewards, terms, truncs, infos)
        if extra:
            self._log.report(
                [Finding("API-6", f"entries for ids that are not possible agents: {brief(extra)}")]
            )
        self._take_dead_steps()
        now = set(env.agents)
        if now != self._members:
            self._gone |= self._members - now
            self._members |= now
        active, next_obs, next_infos = self._next_turn()
        obs.update(next_obs)
        for agent, info in next_infos.items():
            infos.setdefault(agent, info)
        live_terms = require_dict(env.terminations, "env.terminations")
        live_truncs = require_dict(env.truncations, "env.truncations")
        live = self._live(live_terms, live_truncs)
        frozen_obs = self._freeze_obs(obs)
        if self._probe is not None:
            self._probe.received(obs, frozen_obs)
        return StepOutcome(
            frozen_obs,
            ReadOnlyDict(rewards),
            ReadOnlyDict(terms),
            ReadOnlyDict(truncs),
            self._freeze_infos(infos),
            live,
            active,
            self._state(),
            self._extras(),
        )

    def close(self) -> None:
        self._env.close()


def _check_last(env: Any, agent: AgentId) -> tuple[Any, ...]:
    """API-1: ``env.last()`` gives the five values every AEC loop unpacks, while ``agent`` is on
    turn (``obs, reward, termination, truncation, info = env.last()``); returns them (the
    caller checks them with :func:`_last_findings`: the adapter itself reads ``observe()`` and
    the env's dicts)."""
    result = env.last()
    if not isinstance(result, tuple) or len(result) != 5:
        raise violation(
            "API-1",
            "last() must return (observation, reward, termination, truncation, info), got "
            + type(result).__name__
            + (f" of length {len(result)}" if isinstance(result, tuple) else "")
            + f" on the turn of {agent!r}",
            agent,
        )
    return result


def _last_findings(
    last: tuple[Any, ...], agent: AgentId, observed: Any, space: Any
) -> list[Finding]:
    """What ``last()`` gave ``agent`` against the spec, as an AEC loop reads it: its observation
    in the agent's space (SP-1: one that equals ``observe(agent)``'s, which the space validator
    checks, is not tested again), its reward finite (TC-5), its flags booleans (API-5) and its
    info a dict (API-4)."""
    obs, reward, term, trunc, info = last
    found = reward_findings({agent: reward}, _LAST_REWARD)
    if not (
        obs is observed
        or values_equal(obs, observed)  # a list for a Sequence space is judged as observe()'s
        or space is None  # SP-1 says so about observe()'s
        or membership(space)(obs)
    ):
        found.append(
            Finding(
                "SP-1",
                f"observation of {agent!r} in last() is {describe_mismatch(space, obs)}; "
                f"last() must give the observation observe({agent!r}) gives",
                agent=str(agent),
            )
        )
    for name, flag in (("termination", term), ("truncation", trunc)):
        if flag is not True and flag is not False and type(flag) is not np.bool_:
            found.append(
                Finding(
                    "API-5",
                    f"the {name} of {agent!r} in last() must be a bool, got "
                    f"{type(flag).__name__} {brief(flag)}",
                    agent=str(agent),
                )
            )
    if type(info) is not dict and not isinstance(info, Mapping):
        found.append(
            Finding(
                "API-4",
                f"the info of {agent!r} in last() must be a dict, got {type(info).__name__}",
                agent=str(agent),
            )
        )
    return found
