"""Reference env for the checker's own tests: correct in every clause it can exercise.

Three agents observe a ``float32`` vector; ``agent_2`` terminates at step 2 (departure), the rest
are truncated at step 5; ``state()`` is offered. Mutants in ``mutants.py`` each break one clause.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class ReferenceEnv(ParallelEnv):
    metadata = {"name": "reference_v0"}  # noqa: RUF012
    leave_at = 2
    max_cycles = 5

    def __init__(self) -> None:
        self.possible_agents = ["agent_0", "agent_1", "agent_2"]
        self.agents: list[str] = []
        self.t = 0
        self.rng = np.random.default_rng(0)

    @functools.cache  # noqa: B019
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(3)

    def observe(self, agent: str) -> np.ndarray:
        return np.array([self.t, self.possible_agents.index(agent), self.rng.uniform(-1, 1)],
                        dtype=np.float32)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.t = 0
        self.agents = list(self.possible_agents)
        return {a: self.observe(a) for a in self.agents}, {a: {} for a in self.agents}

    def outcome(self, actions: dict[str, Any]):
        if not self.agents and self.t == 0:
            raise RuntimeError("step() before reset()")
        self.t += 1
        obs = {a: self.observe(a) for a in self.agents}
        rewards = {a: float(actions[a]) - 1.0 for a in self.agents}
        terms = {a: a == "agent_2" and self.t >= self.leave_at for a in self.agents}
        truncs = {a: not terms[a] and self.t >= self.max_cycles for a in self.agents}
        infos: dict[str, dict[str, Any]] = {a: {} for a in self.agents}
        return obs, rewards, terms, truncs, infos

    def step(self, actions: dict[str, Any]):
        obs, rewards, terms, truncs, infos = self.outcome(actions)
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        return np.array([self.t, len(self.agents)], dtype=np.float32)
