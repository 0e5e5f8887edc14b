"""The env the trainer holds now, as the validators see it (it changes when the env is rebuilt)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from marlspec.contracts.env_spec import EnvSpec
from marlspec.envs import EnvAdapter

__all__ = ["CurrentEnv"]


class CurrentEnv:
    """Forwards space queries to the adapter the trainer holds now; :meth:`bind` follows a
    rebuild. ``spec`` is that adapter's spec (fixed for an adapter's life)."""

    __slots__ = ("_adapter", "_source", "spec")

    def __init__(self, adapter: EnvAdapter) -> None:
        self.bind(adapter)

    def bind(self, adapter: EnvAdapter) -> None:
        """Forward to ``adapter`` from now on."""
        self._adapter = adapter
        self.spec: EnvSpec = adapter.spec
        # the env itself when the adapter names it (space_source), else the adapter's methods
        self._source: Any = getattr(adapter, "space_source", adapter)

    def observation_space(self, agent: str) -> Any:
        return self._adapter.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self._adapter.action_space(agent)

    def space_methods(self) -> tuple[Callable[[str], Any], Callable[[str], Any]]:
        """The ``observation_space`` and ``action_space`` to ask now: the env's own when its
        adapter names it (``space_source``), looked up again at every call."""
        source = self._source
        return source.observation_space, source.action_space

    def space_answers(self, agents: tuple[str, ...]) -> list[tuple[Any, Any]]:
        """Each agent's observation and action space (:meth:`space_methods`), in the order of
        the validators' own queries (SP-2)."""
        observation_space, action_space = self.space_methods()
        # zip pulls each pair in turn: observation space, then action space, agent by agent
        return list(zip(map(observation_space, agents), map(action_space, agents), strict=True))
