"""Single-bug mutants of the bundled ``RendezvousEnv`` (3 agents, 50-step episodes).

The bugs a new user writes, on an env whose episodes are long enough that a search which pays
for every step of every shrinking attempt is slow: each must fail with its ``CLAUSE``, quickly
(``benchmarks/bench_check.py`` times them against ``RendezvousEnv`` passing).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from marlspec.envs.rendezvous import RendezvousEnv


class LongWrongDtype(RendezvousEnv):
    """SP-1: float64 observations for a float32 space, from the first reset."""

    CLAUSE = "SP-1"

    def _obs(self, agent: str) -> np.ndarray:
        return super()._obs(agent).astype(np.float64)


class LongWrongShape(RendezvousEnv):
    """SP-1: observations of shape (4,) for a space of shape (5,), from the first reset."""

    CLAUSE = "SP-1"

    def _obs(self, agent: str) -> np.ndarray:
        return super()._obs(agent)[:4]


class LongEatsActions(RendezvousEnv):
    """TC-6: clears the joint action it was given, every step."""

    CLAUSE = "TC-6"

    def step(self, actions: dict[str, int]) -> Any:
        result = super().step(actions)
        actions.clear()
        return result


class LongSharedBuffer(RendezvousEnv):
    """TC-7: every observation is one array per agent, rewritten in place each step."""

    CLAUSE = "TC-7"

    def _obs(self, agent: str) -> np.ndarray:
        buffers = self.__dict__.setdefault("_buffers", {})
        fresh = super()._obs(agent)
        buf = buffers.setdefault(agent, fresh)
        buf[:] = fresh
        return buf


class LongShiftingSpace(RendezvousEnv):
    """SP-2: observation_space answers with another space once the episode has stepped."""

    CLAUSE = "SP-2"

    def observation_space(self, agent: str) -> spaces.Box:
        if self._t > 0:
            return spaces.Box(-1.0, 1.0, shape=(5,), dtype=np.float32)
        return super().observation_space(agent)


class LongTruncatedStay(RendezvousEnv):
    """TC-3: agents flagged truncated one step before the limit stay in env.agents a step."""

    CLAUSE = "TC-3"

    def step(self, actions: dict[str, int]) -> Any:
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self._t == self.max_cycles - 1:
            truncs = {a: not terms[a] for a in truncs}
        return obs, rewards, terms, truncs, infos


LONG_MUTANTS: tuple[type[Any], ...] = (
    LongWrongDtype, LongWrongShape, LongEatsActions, LongSharedBuffer, LongShiftingSpace,
    LongTruncatedStay,
)
