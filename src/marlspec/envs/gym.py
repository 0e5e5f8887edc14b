"""Adapter for a single-agent ``gymnasium.Env``: one agent named :data:`GYM_AGENT`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

import numpy as np

from marlspec.checks.findings import FindingLog
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.frozen import ReadOnlyDict, freeze, freeze_mapping
from marlspec.contracts.records import AgentId

from .base import AdapterBase, IntegrityProbe, ResetOutcome, StepOutcome, collect_extras, violation

__all__ = ["GYM_AGENT", "GymAdapter"]

GYM_AGENT: Final = "agent_0"
"""The agent id a Gymnasium env's single agent gets."""


class GymAdapter(AdapterBase):
    """A ``gymnasium.Env`` as a one-agent parallel env."""

    kind = "gymnasium"

    def __init__(self, env: Any, log: FindingLog, probe: IntegrityProbe | None = None) -> None:
        self._env = env
        self._log = log
        self._probe = probe
        self._spec = EnvSpec(
            possible_agents=(GYM_AGENT,),
            observation_spaces=ReadOnlyDict({GYM_AGENT: env.observation_space}),
            action_spaces=ReadOnlyDict({GYM_AGENT: env.action_space}),
            kind=self.kind,
        )

    @property
    def spec(self) -> EnvSpec:
        return self._spec

    @property
    def raw(self) -> Any:
        return self._env

    def observation_space(self, agent: AgentId) -> Any:
        return self._env.observation_space

    def action_space(self, agent: AgentId) -> Any:
        return self._env.action_space

    def reset(self, seed: int | None, options: Mapping[str, Any] | None) -> ResetOutcome:
        result = self._env.reset(seed=seed, options=None if options is None else dict(options))
        if not isinstance(result, tuple) or len(result) != 2:
            raise violation(
                "API-1", f"reset() must return (obs, info), got {type(result).__name__}"
            )
        obs, info = result
        if not isinstance(info, Mapping):
            raise violation(
                "API-4", f"reset() info must be a dict, got {type(info).__name__}", GYM_AGENT
            )
        frozen = freeze_mapping({GYM_AGENT: obs})
        if self._probe is not None:
            self._probe.reset()
            self._probe.received({GYM_AGENT: obs}, frozen)
        agents = (GYM_AGENT,)
        return ResetOutcome(
            frozen,
            ReadOnlyDict({GYM_AGENT: freeze(info)}),
            agents,
            agents,
            extras=collect_extras(self._env),
        )

    def step(
        self, actions: Mapping[AgentId, Any], frozen: Mapping[AgentId, Any] | None = None
    ) -> StepOutcome:
        if set(actions) != {GYM_AGENT}:
            raise violation(
                "TC-1",
                f"a Gymnasium env takes one action for {GYM_AGENT!r}, got "
                f"{sorted(map(str, actions))}",
            )
        sent = self._probe.send(actions, frozen) if self._probe is not None else dict(actions)
        result = self._env.step(sent[GYM_AGENT])
        if not isinstance(result, tuple) or len(result) != 5:
            raise violation(
                "API-1",
                "step() must return (obs, reward, terminated, truncated, info)"
                f", got {type(result).__name__}",
            )
        obs, reward, terminated, truncated, info = result
        for name, flag in (("terminated", terminated), ("truncated", truncated)):
            if not isinstance(flag, bool | np.bool_):
                raise violation(
                    "API-5", f"{name} must be a bool, got {type(flag).__name__}", GYM_AGENT
                )
        if not isinstance(info, Mapping):
            raise violation("API-4", f"info must be a dict, got {type(info).__name__}", GYM_AGENT)
        frozen = freeze_mapping({GYM_AGENT: obs})
        if self._probe is not None:
            self._probe.received({GYM_AGENT: obs}, frozen)
        live: tuple[AgentId, ...] = () if (terminated or truncated) else (GYM_AGENT,)
        return StepOutcome(
            frozen,
            ReadOnlyDict({GYM_AGENT: reward}),
            ReadOnlyDict({GYM_AGENT: terminated}),
            ReadOnlyDict({GYM_AGENT: truncated}),
            ReadOnlyDict({GYM_AGENT: freeze(info)}),
            live,
            live,
            extras=collect_extras(self._env),
        )

    def close(self) -> None:
        self._env.close()
