"""Gymnasium reference env for the checker's own tests: a correct ``gymnasium.Env``.

A walker on a line: the action (0, 1, 2) moves it by -1, 0 or +1 plus seeded noise; it
terminates when it gets 3 away from where it started, and is truncated after ``max_steps``
steps otherwise. The observation is ``float32`` (position, time). ``step`` before ``reset``
raises. Mutants in ``mutants_gym.py`` each break one clause.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces


class ReferenceGymEnv(gymnasium.Env):
    metadata = {"render_modes": []}  # noqa: RUF012
    max_steps = 6
    goal = 3.0

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-100.0, 100.0, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Discrete(3)
        self.started = False
        self.position = 0.0
        self.t = 0

    def observe(self) -> np.ndarray:
        return np.array([self.position, self.t], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.started = True
        self.position = float(self.np_random.uniform(-0.5, 0.5))
        self.t = 0
        return self.observe(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self.started:
            raise RuntimeError("step() before reset()")
        self.t += 1
        self.position += int(action) - 1 + float(self.np_random.uniform(-0.1, 0.1))
        terminated = abs(self.position) >= self.goal
        truncated = not terminated and self.t >= self.max_steps
        return self.observe(), -abs(self.position), terminated, truncated, {}
