"""RandomAgent: uniform random actions, seeded, honouring action masks."""

from __future__ import annotations

import copy
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import AgentId, TrainStart
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback

__all__ = ["RandomAgent", "random_agent"]


def _mask(observation: Any, info: Mapping[str, Any]) -> np.ndarray | None:
    if isinstance(observation, Mapping) and "action_mask" in observation:
        return np.asarray(observation["action_mask"], dtype=np.int8)
    if "action_mask" in info:
        return np.asarray(info["action_mask"], dtype=np.int8)
    return None


class RandomAgent(Callback):
    """Acts uniformly at random for every id it controls (an ``action_mask`` in the observation
    dict or the info is honoured for ``Discrete`` spaces).

    Each id samples from its own copy of its action space, seeded from ``seed`` and the id, so a
    run is reproducible and independent of which other ids exist. Without a seed the agent takes
    the run seed from ``on_train_start`` (and stays unseeded if the run has none).

    Args:
        seed: base seed, or ``None`` to use the run seed.
    """

    deterministic = True
    """Its actions depend only on its seed (or the run seed) and what it observes."""

    def __init__(self, seed: int | None = None) -> None:
        self._seed = seed
        self._base: int | None = seed
        self._spaces: dict[AgentId, Any] = {}

    def on_train_start(self, data: TrainStart) -> None:
        self._base = self._seed if self._seed is not None else data.seed
        self._spaces = {}

    def _space(self, agent: AgentId, space: Any) -> Any:
        own = self._spaces.get(agent)
        if own is None:
            own = copy.deepcopy(space)
            if self._base is not None:
                own.seed((self._base * 1_000_003 + zlib.crc32(str(agent).encode())) % 2**32)
            self._spaces[agent] = own
        return own

    def get_action(self, request: ActionRequest) -> dict[AgentId, Any]:
        actions = {}
        for agent in request.agents:
            space = self._space(agent, request.action_spaces[agent])
            mask = _mask(request.observations[agent], request.infos.get(agent, {}))
            masked = mask is not None and isinstance(space, spaces.Discrete)
            actions[agent] = space.sample(mask=mask) if masked else space.sample()
        return actions


def random_agent(spec: EnvSpec) -> RandomAgent:
    """An agent factory for ``marlspec check-agent``: a :class:`RandomAgent` using the run seed."""
    return RandomAgent()
