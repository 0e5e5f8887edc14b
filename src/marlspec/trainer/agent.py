"""The agent protocol: ``get_action`` is the only call on the action path."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Protocol, runtime_checkable

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.records import AgentId

__all__ = ["ActionRequest", "Agent", "agent_view"]


@dataclass(frozen=True, slots=True)
class ActionRequest:
    """What an agent object is asked to act on at one step.

    Attributes:
        episode: episode index.
        step: step index.
        agents: the active ids this agent object controls; answer for exactly these.
        observations: their observations (read-only).
        infos: their infos (read-only; may carry an ``action_mask``).
        action_spaces: their action spaces: the agents' own copies (see :func:`agent_view`),
            so a change cannot reach the env or the space checks; do not change them (AG-2).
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


def _copy_space(space: Any) -> Any:
    try:
        return copy.deepcopy(space)
    except Exception:  # a space that cannot be copied is handed as it is (check-agent: AG-2)
        return space


def agent_view(spec: EnvSpec) -> EnvSpec:
    """``spec`` with copies of its spaces: what agents are handed, never the env's own objects.

    The trainer gives agents these copies (in ``ActionRequest.action_spaces`` and
    ``TrainStart.env``) and checks actions against the env's own spaces, so an agent that widens
    ``Box.high`` or grows ``Discrete.n`` in place changes only its copy: its out-of-range actions
    are still SP-4 findings. One space object shared by several ids stays one shared copy.
    """
    memo: dict[int, Any] = {}

    def own(space: Any) -> Any:
        if id(space) not in memo:
            memo[id(space)] = _copy_space(space)
        return memo[id(space)]

    return replace(
        spec,
        observation_spaces=ReadOnlyDict({a: own(s) for a, s in spec.observation_spaces.items()}),
        action_spaces=ReadOnlyDict({a: own(s) for a, s in spec.action_spaces.items()}),
        state_space=None if spec.state_space is None else own(spec.state_space),
    )
