"""FoodLine: two foragers on a track of seven cells walk to the food.

A PettingZoo ParallelEnv with ``Discrete(3)`` actions (stay, left, right) and an
``action_mask`` in each info that forbids stepping off the track. A forager that reaches the food
terminates (it leaves the episode); the others are truncated after 25 steps.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

STAY, LEFT, RIGHT = 0, 1, 2
LENGTH = 7


class FoodLine(ParallelEnv):
    metadata = {"name": "food_line_v0"}  # noqa: RUF012
    max_cycles = 25

    def __init__(self) -> None:
        self.possible_agents = ["forager_0", "forager_1"]
        self.agents: list[str] = []
        self.rng = np.random.default_rng(0)
        self.t = 0
        self.food = 0
        self.position: dict[str, int] = {}

    @functools.cache  # noqa: B019 - one space object per agent
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(3)

    def _observe(self, agent: str) -> np.ndarray:
        scale = LENGTH - 1
        return np.array([self.position[agent] / scale, self.food / scale], dtype=np.float32)

    def _info(self, agent: str) -> dict[str, Any]:
        x = self.position[agent]
        mask = np.array([1, int(x > 0), int(x < LENGTH - 1)], dtype=np.int8)
        return {"action_mask": mask}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        self.food = int(self.rng.integers(LENGTH))
        self.position = {}
        for agent in self.agents:
            x = self.food
            while x == self.food:
                x = int(self.rng.integers(LENGTH))
            self.position[agent] = x
        return (
            {a: self._observe(a) for a in self.agents},
            {a: self._info(a) for a in self.agents},
        )

    def step(self, actions: dict[str, Any]) -> Any:
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        self.t += 1
        obs, rewards, terms, truncs, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            move = int(actions[agent])
            x = self.position[agent] + {STAY: 0, LEFT: -1, RIGHT: 1}[move]
            if not 0 <= x < LENGTH:
                raise ValueError(f"{agent} stepped off the track (masked action {move})")
            self.position[agent] = x
            arrived = x == self.food
            obs[agent], infos[agent] = self._observe(agent), self._info(agent)
            rewards[agent] = 1.0 if arrived else -0.1
            terms[agent] = arrived
            truncs[agent] = not arrived and self.t >= self.max_cycles
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


def make_env() -> FoodLine:
    """The env factory marlspec checks (``gate_demo.envs:make_env``)."""
    return FoodLine()
