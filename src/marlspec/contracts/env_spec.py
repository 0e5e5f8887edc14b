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

    def unlike(self, other: EnvSpec) -> str | None:
        """How ``other`` (a rebuilt env's spec) differs from this one in what agents are made
        for: its possible agents and their spaces; ``None`` when it does not."""
        if tuple(other.possible_agents) != tuple(self.possible_agents):
            return (
                f"possible agents {list(other.possible_agents)!r} where the first env had "
                f"{list(self.possible_agents)!r}"
            )
        for agent in self.possible_agents:
            for what, mine, theirs in (
                ("observation", self.observation_spaces, other.observation_spaces),
                ("action", self.action_spaces, other.action_spaces),
            ):
                try:
                    same = bool(theirs[agent] == mine[agent])
                except Exception:  # a space that cannot be compared: not the same
                    same = False
                if not same:
                    return (
                        f"{what} space {theirs.get(agent)!r} for {agent!r} where the first env "
                        f"had {mine[agent]!r}"
                    )
        return None
