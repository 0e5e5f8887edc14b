"""Rendezvous: a small bundled PettingZoo ParallelEnv for demos, tests and benchmarks.

``n_agents`` agents start at seeded random cells of a ``size`` x ``size`` grid and move (stay,
up, down, left, right) towards a shared goal cell. An agent that reaches the goal terminates and
leaves (so agents depart mid-episode); the rest are truncated after ``max_cycles`` steps. Each
step costs -0.01; reaching the goal gives +1. Observations: own position, goal, and steps left,
scaled to [0, 1] (``float32``, shape ``(5,)``); ``state()`` is every agent's position.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

__all__ = ["RendezvousEnv"]

_MOVES = np.array([[0, 0], [0, 1], [0, -1], [-1, 0], [1, 0]], dtype=np.int64)


class RendezvousEnv(ParallelEnv[str, np.ndarray, int]):  # type: ignore[misc]
    """A seeded, deterministic 3-agent (by default) grid task."""

    metadata = {"name": "rendezvous_v0", "render_modes": []}  # noqa: RUF012

    def __init__(self, n_agents: int = 3, size: int = 7, max_cycles: int = 50) -> None:
        if n_agents < 1 or size < 2 or max_cycles < 1:
            raise ValueError("need n_agents >= 1, size >= 2, max_cycles >= 1")
        self.size = size
        self.max_cycles = max_cycles
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self._rng = np.random.default_rng()
        self._pos: dict[str, np.ndarray] = {}
        self._goal = np.zeros(2, dtype=np.int64)
        self._t = 0
        self.state_space = spaces.Box(0.0, 1.0, shape=(2 * n_agents,), dtype=np.float32)
        self._state = np.zeros(2 * n_agents, dtype=np.float32)
        self._index = {a: i for i, a in enumerate(self.possible_agents)}

    @functools.cache  # noqa: B019 - one space object per agent, by design
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(5,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(5)

    def _obs(self, agent: str) -> np.ndarray:
        scale = self.size - 1
        p, g = self._pos[agent], self._goal
        left = (self.max_cycles - self._t) / self.max_cycles
        return np.array(
            [p[0] / scale, p[1] / scale, g[0] / scale, g[1] / scale, left], dtype=np.float32
        )

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self._t = 0
        self._goal = self._rng.integers(0, self.size, size=2)
        for a in self.agents:  # nobody starts on the goal
            start = self._rng.integers(0, self.size, size=2)
            while np.array_equal(start, self._goal):
                start = self._rng.integers(0, self.size, size=2)
            self._place(a, start)
        return {a: self._obs(a) for a in self.agents}, {a: {} for a in self.agents}

    def step(
        self, actions: dict[str, int]
    ) -> tuple[
        dict[str, np.ndarray],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        if not self._pos:
            raise RuntimeError("step() before reset(): call reset() first")
        self._t += 1
        obs: dict[str, np.ndarray] = {}
        rewards: dict[str, float] = {}
        terms: dict[str, bool] = {}
        truncs: dict[str, bool] = {}
        infos: dict[str, dict[str, Any]] = {}
        for a in self.agents:
            move = _MOVES[int(actions[a])]
            self._place(a, np.clip(self._pos[a] + move, 0, self.size - 1))
            arrived = bool(np.array_equal(self._pos[a], self._goal))
            rewards[a] = 1.0 if arrived else -0.01
            terms[a] = arrived
            truncs[a] = not arrived and self._t >= self.max_cycles
            obs[a] = self._obs(a)
            infos[a] = {}
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def _place(self, agent: str, position: np.ndarray) -> None:
        self._pos[agent] = position
        i = 2 * self._index[agent]
        self._state[i] = position[0] / (self.size - 1)
        self._state[i + 1] = position[1] / (self.size - 1)

    def state(self) -> np.ndarray:
        return self._state.copy()

    def close(self) -> None:
        self.agents = []
