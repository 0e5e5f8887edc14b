"""Adapter for PettingZoo ``ParallelEnv``: used as it is."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from marlspec.checks.findings import Finding, FindingLog, brief
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.extras import EMPTY_EXTRAS
from marlspec.contracts.frozen import (
    ReadOnlyDict,
    freeze,
    freeze_infos,
    freeze_mapping,
    take_mapping,
)
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import AgentId

from .base import (
    AdapterBase,
    IntegrityProbe,
    ResetOutcome,
    StepOutcome,
    call_state,
    check_infos,
    check_outcome_types,
    collect_extras,
    offers_state,
    possible_agents,
    refuse_listed_twice,
    report_departed,
    require_dict,
    strangers,
    violation,
)

__all__ = ["ParallelAdapter"]

_outcome = tuple.__new__
"""Builds a StepOutcome from all its fields without the NamedTuple's Python-level ``__new__``."""


class ParallelAdapter(AdapterBase):
    """A PettingZoo ``ParallelEnv`` with its returns checked and frozen.

    Args:
        env: the env.
        log: where SHOULD findings go (API-6).
        probe: when given, TC-6 and TC-7 are checked at every step.
        checks: check API-2, API-4, API-5 and API-6 at every step (the trainer turns them off
            with ``validation=None``). Return shapes (API-1) and observations for every live
            agent (API-3) are always checked: no transition can be built without them.
    """

    kind = "parallel"

    def __init__(
        self,
        env: Any,
        log: FindingLog,
        probe: IntegrityProbe | None = None,
        *,
        checks: bool = True,
    ) -> None:
        self._env = env
        self.space_source = env
        """Whose ``observation_space(agent)`` and ``action_space(agent)`` answer (what the two
        methods below forward to): the validators ask it directly at every step (SP-2)."""
        self._checks = checks
        self._log = log
        self._probe = probe
        self._possible = possible_agents(env)
        self._possible_set = frozenset(self._possible)
        self._left: set[AgentId] = set()
        # possible agents that have not left: keys outside it are strangers or departed
        self._allowed: frozenset[AgentId] = self._possible_set
        self._previous: tuple[AgentId, ...] = ()
        self._extras_provider = callable(getattr(env, "marlspec_extras", None))
        self._keep_obs = self._keep_infos = self._keep_state = self._keep_extras = True
        self._spec = EnvSpec(
            possible_agents=self._possible,
            observation_spaces=ReadOnlyDict({a: env.observation_space(a) for a in self._possible}),
            action_spaces=ReadOnlyDict({a: env.action_space(a) for a in self._possible}),
            has_state=offers_state(env),
            state_space=getattr(env, "state_space", None),
            kind=self.kind,
        )

    def capture(self, needs: Needs) -> None:
        super().capture(needs)
        # observations are copied for the probe too: it compares the env's objects with them
        self._keep_obs = Needs.OBSERVATIONS in needs or self._probe is not None
        self._keep_infos = Needs.INFOS in needs
        self._keep_state = Needs.STATE in needs and self._spec.has_state
        self._keep_extras = Needs.EXTRAS in needs and self._extras_provider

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

    def _live(self) -> tuple[AgentId, ...]:
        agents = getattr(self._env, "agents", None)
        if agents is None:
            raise violation("API-1", "the env has no agents attribute (the live agent ids)")
        live = tuple(agents)
        if not self._allowed.issuperset(live):
            for agent in live:
                if agent not in self._possible_set:
                    raise violation(
                        "API-2", f"agent {agent!r} is live but not in possible_agents", agent
                    )
                if agent in self._left:
                    raise violation(
                        "API-2",
                        f"agent {agent!r} left the episode and came back (agents are never "
                        "revived within an episode)",
                        agent,
                    )
        if live != self._previous:
            refuse_listed_twice(live, "env.agents (each live agent once)")
            gone = set(self._previous).difference(live)
            if gone:
                self._left.update(gone)
                self._allowed = self._possible_set.difference(self._left)
            self._previous = live
            return live
        return self._previous  # the same object while nobody leaves

    def _state(self) -> Any:
        if not self._spec.has_state:
            return None
        state = call_state(self._env)
        if type(state) is np.ndarray and not state.dtype.hasobject:
            frozen: Any = state.copy()
            frozen.setflags(False)  # write=False, positional (numpy's stub names it only)
            return frozen
        return freeze(np.asarray(state))

    def _observed(
        self, live: tuple[AgentId, ...], obs: Mapping[Any, Any], infos: Mapping[Any, Any], when: str
    ) -> None:
        for agent in live:
            if agent not in obs:
                raise violation(
                    "API-3", f"{when} returned no observation for live agent {agent!r}", agent
                )
            if agent not in infos:
                raise violation("API-3", f"{when} returned no info for live agent {agent!r}", agent)

    def _warn_strangers(self, *dicts: Mapping[Any, Any]) -> None:
        possible = self._possible_set
        for d in dicts:
            if not d.keys() <= possible:
                break
        else:
            return
        extra = strangers(possible, *dicts)
        if extra:
            self._log.report(
                [
                    Finding(
                        "API-6",
                        f"entries for ids that are not possible agents: {brief(extra)}; keep "
                        "shared data out of the per-agent dicts",
                    )
                ]
            )

    def _report_departed(self, **dicts: Mapping[Any, Any]) -> None:
        """API-8: entries for agents that left the episode at an earlier step."""
        report_departed(self._log, self._left, "step() returned", dicts)

    def _departed_or_strangers(
        self,
        obs: dict[Any, Any],
        rewards: dict[Any, Any],
        terms: dict[Any, Any],
        truncs: dict[Any, Any],
        infos: dict[Any, Any],
    ) -> tuple[AgentId, ...]:
        """A step whose dicts have a key outside ``_allowed``: API-8 for agents that left at an
        earlier step, then the live agents (``_live``), then API-6 for ids that are not possible
        agents. Returns the live agents."""
        left = self._left
        if left and not (
            left.isdisjoint(obs)
            and left.isdisjoint(rewards)
            and left.isdisjoint(terms)
            and left.isdisjoint(truncs)
            and left.isdisjoint(infos)
        ):
            self._report_departed(
                observations=obs, rewards=rewards, terminations=terms, truncations=truncs,
                infos=infos,
            )  # fmt: skip
        live = self._live()
        self._warn_strangers(obs, rewards, terms, truncs, infos)
        return live

    def reset(self, seed: int | None, options: Mapping[str, Any] | None) -> ResetOutcome:
        result = self._env.reset(seed=seed, options=None if options is None else dict(options))
        if not isinstance(result, tuple) or len(result) != 2:
            raise violation(
                "API-1", f"reset() must return (observations, infos), got {type(result).__name__}"
            )
        obs = require_dict(result[0], "reset() observations")
        infos = require_dict(result[1], "reset() infos")
        self._left = set()
        self._allowed = self._possible_set
        self._previous = ()
        live = self._live()
        self._observed(live, obs, infos, "reset()")
        check_infos(infos)
        self._warn_strangers(obs, infos)
        frozen_obs = freeze_mapping(obs) if self._keep_obs else obs
        if self._probe is not None:
            self._probe.reset()
            self._probe.received(obs, frozen_obs)
        return ResetOutcome(
            frozen_obs,
            freeze_infos(infos) if self._keep_infos else infos,
            live,
            live,
            self._state() if self._keep_state else None,
            collect_extras(self._env) if self._keep_extras else EMPTY_EXTRAS,
        )

    def step(
        self, actions: Mapping[AgentId, Any], frozen: Mapping[AgentId, Any] | None = None
    ) -> StepOutcome:
        return _outcome(StepOutcome, self.step_fields(actions, frozen))

    def step_fields(
        self, actions: Mapping[AgentId, Any], frozen: Mapping[AgentId, Any] | None = None
    ) -> tuple[Any, ...]:
        """:meth:`step`'s outcome as a plain tuple (what the trainer calls: see
        :func:`~marlspec.envs.base.stepper`)."""
        # the trainer hands over a dict of its own; the probe keeps a copy to compare with
        probe = self._probe
        env = self._env
        result = env.step(actions if probe is None else probe.send(actions, frozen))
        if not isinstance(result, tuple) or len(result) != 5:
            raise violation(
                "API-1",
                "step() must return (observations, rewards, terminations, "
                f"truncations, infos), got {type(result).__name__}"
                + (f" of length {len(result)}" if isinstance(result, tuple) else ""),
            )
        obs, rewards, terms, truncs, infos = result
        del result  # obs is held in one local only: take_mapping may take its arrays
        exact = type(obs) is type(rewards) is type(terms) is type(truncs) is type(infos) is dict
        if not exact:
            obs = require_dict(obs, "step() observations")
            rewards = require_dict(rewards, "step() rewards")
            terms = require_dict(terms, "step() terminations")
            truncs = require_dict(truncs, "step() truncations")
            infos = require_dict(infos, "step() infos")
        acted = self._previous  # the agents live before the step: the trainer's active
        if self._checks:
            check_outcome_types(terms, truncs, infos)
            allowed = self._allowed  # before _live() adds those leaving at this step
            if (  # issuperset iterates a dict's keys (no view, no set)
                allowed.issuperset(obs)
                and allowed.issuperset(rewards)
                and allowed.issuperset(terms)
                and allowed.issuperset(truncs)
                and allowed.issuperset(infos)
            ):  # no key of an agent that left, none of a stranger: one test for both
                live = self._live()
            else:
                live = self._departed_or_strangers(obs, rewards, terms, truncs, infos)
        else:
            live = tuple(env.agents)
            if live != acted:
                self._previous = live
            else:
                live = acted
        complete = None
        # nobody left, and exact dicts (another mapping's `in` may say yes to a key it lacks):
        # API-3 and TC-2 in one pass, on the env's own dicts
        if live is acted and exact:
            for agent in live:
                if (
                    agent not in obs
                    or agent not in infos
                    or agent not in rewards
                    or agent not in terms
                    or agent not in truncs
                ):
                    break
            else:
                complete = live
        if complete is None:
            for agent in live:  # API-3, agent by agent (cheaper than two keys() >= set tests)
                if agent not in obs or agent not in infos:
                    self._observed(live, obs, infos, "step()")  # which one is missing
                    break
        # arrays nobody but the dict can reach are taken in place; the probe compares the others
        # (copies: the env may still hold and rewrite the originals) at the next step (TC-7)
        frozen_obs = take_mapping(obs) if self._keep_obs else obs
        if probe is not None:
            probe.received(obs, frozen_obs)
        return (
            frozen_obs,
            ReadOnlyDict(rewards),
            ReadOnlyDict(terms),
            ReadOnlyDict(truncs),
            freeze_infos(infos) if self._keep_infos else infos,
            live,
            live,
            self._state() if self._keep_state else None,
            collect_extras(env) if self._keep_extras else EMPTY_EXTRAS,
            complete,
        )

    def close(self) -> None:
        self._env.close()
