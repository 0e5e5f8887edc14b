"""The agent protocol: ``get_action`` is the only call on the action path."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from marlspec.contracts.records import AgentId

__all__ = ["ActionRequest", "Agent"]


@dataclass(frozen=True, slots=True)
class ActionRequest:
    """What an agent object is asked to act on at one step.

    Attributes:
        episode: episode index.
        step: step index.
        agents: the active ids this agent object controls; answer for exactly these.
        observations: their observations (read-only).
        infos: their infos (read-only; may carry an ``action_mask``).
        action_spaces: their action spaces.
    """

    episode: int
    step: int
    agents: tuple[AgentId, ...]
    observations: Mapping[AgentId, Any]
    infos: Mapping[AgentId, Mapping[str, Any]]
    action_spaces: Mapping[AgentId, Any]


@runtime_checkable
class Agent(Protocol):
    """Anything with ``get_action``. Event hooks (see :class:`~marlspec.trainer.Callback`) are
    optional: define any of them, or subclass ``Callback``, and they are called in the agents'
    place of the dispatch order. One agent object may control several agent ids.
    """

    def get_action(self, request: ActionRequest) -> Mapping[AgentId, Any]:
        """Return one action for each id in ``request.agents``."""
        ...
