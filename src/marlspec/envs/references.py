"""Reference envs for certifying agents: every common space kind, masks and departures.

``marlspec check-agent`` runs an agent on each of these when no ``--env`` is given:

* :class:`MaskedGrid`: ``Discrete`` actions with an ``action_mask`` in the infos (illegal moves
  into walls), agents that terminate (leave) mid-episode;
* :class:`BoxControl`: continuous ``Box`` actions, truncation at a time limit;
* :class:`DictMulti`: ``Dict`` observations with an ``action_mask`` entry, heterogeneous
  ``Discrete`` (masked) and ``MultiDiscrete`` actions.

All are seeded, deterministic PettingZoo ParallelEnvs that refuse to step before reset.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

__all__ = ["REFERENCE_ENVS", "BoxControl", "DictMulti", "MaskedGrid"]

_Step = tuple[
    dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
]


class _Base(ParallelEnv[str, Any, Any]):  # type: ignore[misc]
    max_cycles = 20

    def __init__(self, n_agents: int = 3) -> None:
        self.possible_agents = [f"agent_{i}" for i in range(n_agents)]
        self.agents: list[str] = []
        self.rng = np.random.default_rng(0)
        self.t = 0
        self.started = False

    def _begin(self, seed: int | None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        self.started = True

    def _check_started(self) -> None:
        if not self.started:
            raise RuntimeError("step() before reset()")

    def close(self) -> None:
        self.agents = []


class MaskedGrid(_Base):
    """Agents walk a 5x5 grid to a goal; moves into walls are masked; arrivals leave."""

    metadata = {"name": "masked_grid_v0"}  # noqa: RUF012
    size = 5
    _moves = ((0, 0), (0, 1), (0, -1), (-1, 0), (1, 0))

    @functools.cache  # noqa: B019 - one space object per agent, by design
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(4,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(5)

    def _mask(self, agent: str) -> np.ndarray:
        x, y = self.pos[agent]
        return np.array(
            [1]
            + [
                int(0 <= x + dx < self.size and 0 <= y + dy < self.size)
                for dx, dy in self._moves[1:]
            ],
            dtype=np.int8,
        )

    def _obs(self, agent: str) -> np.ndarray:
        x, y = self.pos[agent]
        s = self.size - 1
        return np.array([x / s, y / s, self.goal[0] / s, self.goal[1] / s], dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self._begin(seed)
        self.goal = tuple(int(v) for v in self.rng.integers(0, self.size, 2))
        self.pos = {
            a: tuple(int(v) for v in self.rng.integers(0, self.size, 2)) for a in self.agents
        }
        for a in self.agents:
            while self.pos[a] == self.goal:
                self.pos[a] = tuple(int(v) for v in self.rng.integers(0, self.size, 2))
        return (
            {a: self._obs(a) for a in self.agents},
            {a: {"action_mask": self._mask(a)} for a in self.agents},
        )

    def step(self, actions: dict[str, Any]) -> _Step:
        self._check_started()
        self.t += 1
        obs, rew, term, trunc, info = {}, {}, {}, {}, {}
        for a in self.agents:
            move = int(actions[a])
            if not self._mask(a)[move]:
                raise ValueError(f"{a} took the masked action {move}")
            dx, dy = self._moves[move]
            self.pos[a] = (self.pos[a][0] + dx, self.pos[a][1] + dy)
            arrived = self.pos[a] == self.goal
            obs[a], rew[a] = self._obs(a), 1.0 if arrived else -0.05
            term[a], trunc[a] = arrived, not arrived and self.t >= self.max_cycles
            info[a] = {"action_mask": self._mask(a)}
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        return obs, rew, term, trunc, info


class BoxControl(_Base):
    """Two agents push a point towards the origin with continuous forces."""

    metadata = {"name": "box_control_v0"}  # noqa: RUF012

    def __init__(self) -> None:
        super().__init__(n_agents=2)

    @functools.cache  # noqa: B019
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self._begin(seed)
        self.point = self.rng.uniform(-5, 5, 2).astype(np.float32)
        return {a: self.point.copy() for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> _Step:
        self._check_started()
        self.t += 1
        push = sum(np.asarray(actions[a], dtype=np.float32) for a in self.agents)
        self.point = np.clip(self.point + 0.5 * push, -10, 10).astype(np.float32)
        reward = -float(np.linalg.norm(self.point))
        done = self.t >= self.max_cycles
        agents, self.agents = self.agents, [] if done else self.agents
        return (
            {a: self.point.copy() for a in agents},
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, done),
            {a: {} for a in agents},
        )


class DictMulti(_Base):
    """Dict observations with an ``action_mask`` entry; heterogeneous actions: ``agent_0`` and
    ``agent_1`` choose one of three levers (``Discrete(3)``, one lever masked each step),
    ``agent_2`` a lever and a boost (``MultiDiscrete([3, 2])``, unmasked)."""

    metadata = {"name": "dict_multi_v0"}  # noqa: RUF012

    @functools.cache  # noqa: B019
    def observation_space(self, agent: str) -> spaces.Dict:
        return spaces.Dict(
            {
                "level": spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32),
                "phase": spaces.Discrete(4),
                "action_mask": spaces.MultiBinary(3),
            }
        )

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Space[Any]:
        if agent == "agent_2":
            return spaces.MultiDiscrete([3, 2])
        return spaces.Discrete(3)

    def _obs(self) -> dict[str, Any]:
        mask = np.ones(3, dtype=np.int8)
        mask[self.t % 3] = 0
        return {"level": self.level.copy(), "phase": self.t % 4, "action_mask": mask}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self._begin(seed)
        self.level = self.rng.uniform(0, 1, 3).astype(np.float32)
        return {a: self._obs() for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> _Step:
        self._check_started()
        rewards = {}
        for a in self.agents:
            if a == "agent_2":
                lever, boost = (int(v) for v in np.asarray(actions[a]).reshape(-1)[:2])
            else:
                lever, boost = int(actions[a]), 0
                if lever == self.t % 3:
                    raise ValueError(f"{a} pulled the masked lever {lever}")
            self.level[lever] = min(1.0, self.level[lever] + 0.1 * (1 + boost))
            rewards[a] = float(self.level.mean())
        self.t += 1
        done = self.t >= self.max_cycles
        agents, self.agents = self.agents, [] if done else self.agents
        return (
            {a: self._obs() for a in agents},
            rewards,
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, done),
            {a: {} for a in agents},
        )


REFERENCE_ENVS: dict[str, type[_Base]] = {
    "masked_grid": MaskedGrid,
    "box_control": BoxControl,
    "dict_multi": DictMulti,
}
"""The bundled envs ``check-agent`` uses by default, by name."""
