"""AEC reference env for the checker's own tests: a correct PettingZoo ``AECEnv``.

Three agents take turns in ``possible_agents`` order and observe a ``float32`` vector (turn
count, own index, seeded noise). ``agent_2`` terminates on its second turn (it leaves while the
others go on, through PettingZoo's dead-step protocol); after ``max_turns`` turns every remaining
agent is truncated. ``state()`` is offered; ``step`` before ``reset`` raises. Mutants in
``mutants_aec.py`` each break one clause.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import AECEnv


class ReferenceAecEnv(AECEnv):
    metadata = {"name": "reference_aec_v0", "is_parallelizable": False}  # noqa: RUF012
    leave_on_turn = 2
    """agent_2 terminates on its own turn number ``leave_on_turn`` (1-based)."""
    max_turns = 10

    def __init__(self) -> None:
        super().__init__()
        self.possible_agents = ["agent_0", "agent_1", "agent_2"]
        self.agents: list[str] = []
        self.rng = np.random.default_rng(0)
        self.started = False
        self.turns = 0
        self.own_turns: dict[str, int] = {}
        self.noise: dict[str, float] = {}

    @functools.cache  # noqa: B019
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-100.0, 100.0, shape=(3,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(3)

    def observe(self, agent: str) -> np.ndarray:
        return np.array(
            [self.turns, self.possible_agents.index(agent), self.noise[agent]], dtype=np.float32
        )

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.started = True
        self.turns = 0
        self.agents = list(self.possible_agents)
        self.rewards = {a: 0.0 for a in self.agents}
        self._cumulative_rewards = {a: 0.0 for a in self.agents}
        self.terminations = {a: False for a in self.agents}
        self.truncations = {a: False for a in self.agents}
        self.infos = {a: {} for a in self.agents}
        self.own_turns = {a: 0 for a in self.agents}
        self.noise = {a: float(self.rng.uniform(-1, 1)) for a in self.agents}
        self._skip_agent_selection = None
        self.agent_selection = self.agents[0]

    def next_agent(self, after: str) -> str | None:
        """The next agent in turn order that is live and not done, if any."""
        order = self.agents
        start = order.index(after)
        for offset in range(1, len(order) + 1):
            candidate = order[(start + offset) % len(order)]
            if not (self.terminations[candidate] or self.truncations[candidate]):
                return candidate
        return None

    def play(self, agent: str, action: Any) -> None:
        """The turn's effect: reward, fresh noise, and the flags it sets."""
        self.turns += 1
        self.own_turns[agent] += 1
        self._clear_rewards()
        self._cumulative_rewards[agent] = 0.0
        self.rewards[agent] = float(action) - 1.0
        self.noise[agent] = float(self.rng.uniform(-1, 1))
        if agent == "agent_2" and self.own_turns[agent] >= self.leave_on_turn:
            self.terminations[agent] = True
        if self.turns >= self.max_turns:
            for other in self.agents:
                if not self.terminations[other]:
                    self.truncations[other] = True

    def step(self, action: Any) -> None:
        if not self.started:
            raise RuntimeError("step() before reset()")
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            return
        self.play(agent, action)
        self.agent_selection = self.next_agent(agent) or agent
        self._deads_step_first()
        self._accumulate_rewards()

    def state(self) -> np.ndarray:
        return np.array([self.turns, len(self.agents)], dtype=np.float32)
