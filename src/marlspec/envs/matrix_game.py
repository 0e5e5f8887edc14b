"""The two-step cooperative matrix game of the QMIX paper, as a PettingZoo ``ParallelEnv``.

Rashid et al. 2018, section 6.1 and Fig. 3 (a): two agents, three states. In state 1 agent 1's
action chooses the next state (action 0: state 2A, action 1: state 2B); agent 2's action does not
matter and nothing is paid. In state 2A every joint action pays 7; in state 2B the joint action
``(a1, a2)`` pays ``[[0, 1], [1, 8]][a1][a2]``. Then the episode terminates. The optimal joint
return is 8 (2B, then both choose action 1); a value factorisation that can only add per-agent
values (VDN) settles on 7, because under exploration the additive fit of 2B's payoffs stays
below 7.

Each agent observes the one-hot of the current state (``state()`` returns it too) and receives
the team payoff (a common reward).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

__all__ = ["PAYOFF_2A", "PAYOFF_2B", "TwoStepGame"]

PAYOFF_2A = np.full((2, 2), 7.0)
"""State 2A pays 7 whatever the joint action."""
PAYOFF_2B = np.array([[0.0, 1.0], [1.0, 8.0]])
"""State 2B pays 8 only when both agents choose action 1."""

_STATE_1, _STATE_2A, _STATE_2B = 0, 1, 2


class TwoStepGame(ParallelEnv[str, np.ndarray, int]):  # type: ignore[misc]
    """Two agents, two steps, the payoffs of the QMIX paper's Fig. 3 (a)."""

    metadata = {"name": "two_step_game_v0", "render_modes": []}  # noqa: RUF012

    def __init__(self) -> None:
        self.possible_agents = ["agent_0", "agent_1"]
        self.agents: list[str] = []
        self.state_space = spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)
        self._where = _STATE_1

    @functools.cache  # noqa: B019 - one space object per agent, by design
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(0.0, 1.0, shape=(3,), dtype=np.float32)

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(2)

    def state(self) -> np.ndarray:
        one_hot = np.zeros(3, dtype=np.float32)
        one_hot[self._where] = 1.0
        return one_hot

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        self.agents = list(self.possible_agents)
        self._where = _STATE_1
        return {a: self.state() for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[Any, Any, Any, Any, Any]:
        if not self.agents:
            raise RuntimeError("step() before reset() or after the episode ended")
        a1, a2 = int(actions["agent_0"]), int(actions["agent_1"])
        if self._where == _STATE_1:
            self._where = _STATE_2A if a1 == 0 else _STATE_2B
            reward, done = 0.0, False
        else:
            payoff = PAYOFF_2A if self._where == _STATE_2A else PAYOFF_2B
            reward, done = float(payoff[a1, a2]), True
        agents = self.agents
        observations = {a: self.state() for a in agents}
        if done:
            self.agents = []
        return (
            observations,
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, done),
            dict.fromkeys(agents, False),
            {a: {} for a in agents},
        )

    def close(self) -> None:
        self.agents = []
