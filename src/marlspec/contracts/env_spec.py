"""EnvSpec: what an agent factory needs to know about the env it will face."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from marlspec.contracts.records import AgentId

__all__ = ["EnvSpec"]


@dataclass(frozen=True, slots=True)
class EnvSpec:
    """The agent ids and spaces of an env, read once from it.

    Attributes:
        possible_agents: every agent id the env may have, in the env's order.
        observation_spaces: each agent's observation space.
        action_spaces: each agent's action space.
        has_state: whether the env offers a global ``state()``.
        state_space: the state space when the env declares one.
        kind: which interface the env has: ``"parallel"``, ``"aec"`` or ``"gymnasium"``.
    """

    possible_agents: tuple[AgentId, ...]
    observation_spaces: Mapping[AgentId, Any]
    action_spaces: Mapping[AgentId, Any]
    has_state: bool = False
    state_space: Any = None
    kind: str = "parallel"
