"""Certify an env from Python with ``check_env``, then replay the reproducer of its failure.

Run it: ``python examples/check_env.py``. ``Walkers`` has one bug; ``FixedWalkers`` fixes it.
The env is named by a ``file.py:attr`` target, so the checking child can import it; the work is
under ``if __name__ == "__main__"`` because the child imports this file too.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from marlspec.conformance import check_env, replay_reproducer


class Walkers(ParallelEnv):
    """Two walkers on a line, truncated after 8 steps. The bug: the reward is the mean of the
    walker's wall penalties so far, and the mean of no penalties is NaN."""

    metadata = {"name": "walkers_v0"}  # noqa: RUF012

    def __init__(self) -> None:
        self.possible_agents = ["walker_0", "walker_1"]
        self.agents: list[str] = []
        self.rng = np.random.default_rng(0)

    @functools.cache  # noqa: B019 - one space object per agent, as PettingZoo recommends
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-10.0, 10.0, shape=(1,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(3)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.t = 0
        self.agents = list(self.possible_agents)
        self.position = {a: float(self.rng.uniform(-1, 1)) for a in self.agents}
        self.penalties: dict[str, list[float]] = {a: [] for a in self.agents}
        return self.observations(), {a: {} for a in self.agents}

    def observations(self) -> dict[str, np.ndarray]:
        return {a: np.array([self.position[a]], dtype=np.float32) for a in self.agents}

    def reward(self, agent: str) -> float:
        with np.errstate(all="ignore"):
            return -float(np.mean(self.penalties[agent]))

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() before reset()")
        self.t += 1
        for agent, action in actions.items():
            moved = self.position[agent] + int(action) - 1
            if abs(moved) > 5:
                self.penalties[agent].append(1.0)
            self.position[agent] = float(np.clip(moved, -5, 5))
        rewards = {a: self.reward(a) for a in self.agents}
        terminations = {a: False for a in self.agents}
        truncations = {a: self.t >= 8 for a in self.agents}
        observations, infos = self.observations(), {a: {} for a in self.agents}
        self.agents = [] if self.t >= 8 else self.agents
        return observations, rewards, terminations, truncations, infos


class FixedWalkers(Walkers):
    """The fix: no penalty so far means a reward of 0."""

    def reward(self, agent: str) -> float:
        penalties = self.penalties[agent]
        return -sum(penalties) / len(penalties) if penalties else 0.0


def main() -> None:
    here = Path(__file__).resolve()
    report = check_env(f"{here}:Walkers", seed=0)
    print(f"verdict: {report.verdict}")
    print(f"violated clauses: {sorted({f.clause for f in report.violations})}")
    repro = report.reproducers["TC-5"]
    print(f"reproducer for {repro.clause}: seed {repro.seed}, {repro.steps} step(s)")
    replayed = replay_reproducer(repro)
    print(f"replayed: {sorted({f.clause for f in replayed.violations})}")

    fixed = check_env(f"{here}:FixedWalkers", seed=0)
    skipped = [c.name for c in fixed.checks if c.status == "skip"]
    print(f"fixed: {fixed.verdict}, not exercised: {skipped}")


if __name__ == "__main__":
    main()
