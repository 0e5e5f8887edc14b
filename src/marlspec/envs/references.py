"""Reference envs for certifying agents: every common space kind, masks and departures.

``marlspec check-agent`` runs an agent on each of these when no ``--env`` is given:

* :class:`MaskedGrid`: ``Discrete`` actions with an ``action_mask`` in the infos (illegal moves
  into walls), agents that terminate (leave) mid-episode;
* :class:`BoxControl`: continuous ``Box`` actions, truncation at a time limit;
* :class:`DictMulti`: ``Dict`` observations with an ``action_mask`` entry, heterogeneous
  ``Discrete`` (masked) and ``MultiDiscrete`` actions.

Departures do not wait for the policy: in every episode, whatever the agent does, one agent
leaves mid-episode on a schedule drawn at reset from the episode's seed (``MaskedGrid``:
``agent_0`` terminates and ``agent_1`` is truncated at step 2 or 3, and every agent starts at
least 4 moves from the goal, so the others are still there;
``BoxControl``: ``agent_1`` is truncated at a step in 4..10; ``DictMulti``: ``agent_2``
terminates at a step in 4..10), and the masked envs offer, at every step ``t`` with
``t % 4 == 2``, a mask with exactly one legal action (never action 0 in ``MaskedGrid``: the move
towards the goal). All are seeded, deterministic PettingZoo ParallelEnvs that refuse to step
before reset.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

__all__ = ["FORCED_EVERY", "REFERENCE_ENVS", "BoxControl", "DictMulti", "MaskedGrid"]

FORCED_EVERY = 4
"""The masked envs offer exactly one legal action at every step ``t`` (counted from 0) with
``t % FORCED_EVERY == 2``, whatever the agent did before."""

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
        """The moves allowed at step ``self.t``: into no wall; at a forced step only the first
        move towards the goal (the agent is never on the goal while it is active)."""
        x, y = self.pos[agent]
        if self.t % FORCED_EVERY == 2:
            gx, gy = self.goal
            towards = (int(np.sign(gx - x)), 0) if gx != x else (0, int(np.sign(gy - y)))
            return np.array([int(move == towards) for move in self._moves], dtype=np.int8)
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
        for a in self.agents:  # at least 4 moves from the goal: nobody arrives before step 4
            while abs(self.pos[a][0] - self.goal[0]) + abs(self.pos[a][1] - self.goal[1]) < 4:
                self.pos[a] = tuple(int(v) for v in self.rng.integers(0, self.size, 2))
        # forced departures, drawn here from the seed: independent of what the agents do, and
        # before anybody can arrive, so the others stay on after them
        first, *rest = self.possible_agents
        self.term_at = {first: int(self.rng.integers(2, 4))}
        self.trunc_at = {rest[0]: int(self.rng.integers(2, 4))} if rest else {}
        self.masks = {a: self._mask(a) for a in self.agents}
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
            if not self.masks[a][move]:
                raise ValueError(f"{a} took the masked action {move}")
            dx, dy = self._moves[move]
            self.pos[a] = (self.pos[a][0] + dx, self.pos[a][1] + dy)
            arrived = self.pos[a] == self.goal
            obs[a], rew[a] = self._obs(a), 1.0 if arrived else -0.05
            term[a] = arrived or self.term_at.get(a) == self.t
            trunc[a] = not term[a] and (self.t >= self.max_cycles or self.trunc_at.get(a) == self.t)
        self.agents = [a for a in self.agents if not (term[a] or trunc[a])]
        self.masks = {a: self._mask(a) for a in obs}
        info = {a: {"action_mask": self.masks[a]} for a in obs}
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
        self.trunc_at = {"agent_1": int(self.rng.integers(4, 11))}  # forced, policy-independent
        return {a: self.point.copy() for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> _Step:
        self._check_started()
        self.t += 1
        push = sum(np.asarray(actions[a], dtype=np.float32) for a in self.agents)
        self.point = np.clip(self.point + 0.5 * push, -10, 10).astype(np.float32)
        reward = -float(np.linalg.norm(self.point))
        agents = self.agents
        trunc = {a: self.t >= self.max_cycles or self.trunc_at.get(a) == self.t for a in agents}
        self.agents = [a for a in agents if not trunc[a]]
        return (
            {a: self.point.copy() for a in agents},
            dict.fromkeys(agents, reward),
            dict.fromkeys(agents, False),
            trunc,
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

    def _mask(self) -> np.ndarray:
        """The levers allowed at step ``self.t``: all but one; at a forced step only one."""
        if self.t % FORCED_EVERY == 2:
            mask = np.zeros(3, dtype=np.int8)
            mask[(self.t + 2) % 3] = 1
            return mask
        mask = np.ones(3, dtype=np.int8)
        mask[self.t % 3] = 0
        return mask

    def _obs(self) -> dict[str, Any]:
        return {"level": self.level.copy(), "phase": self.t % 4, "action_mask": self._mask()}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self._begin(seed)
        self.level = self.rng.uniform(0, 1, 3).astype(np.float32)
        self.term_at = {"agent_2": int(self.rng.integers(4, 11))}  # forced, policy-independent
        return {a: self._obs() for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> _Step:
        self._check_started()
        rewards = {}
        allowed = self._mask()
        for a in self.agents:
            if a == "agent_2":
                lever, boost = (int(v) for v in np.asarray(actions[a]).reshape(-1)[:2])
            else:
                lever, boost = int(actions[a]), 0
                if not allowed[lever]:
                    raise ValueError(f"{a} pulled the masked lever {lever}")
            self.level[lever] = min(1.0, self.level[lever] + 0.1 * (1 + boost))
            rewards[a] = float(self.level.mean())
        self.t += 1
        done = self.t >= self.max_cycles
        agents = self.agents
        term = {a: self.term_at.get(a) == self.t and not done for a in agents}
        self.agents = [] if done else [a for a in agents if not term[a]]
        return (
            {a: self._obs() for a in agents},
            rewards,
            term,
            {a: done for a in agents},
            {a: {} for a in agents},
        )


REFERENCE_ENVS: dict[str, type[_Base]] = {
    "masked_grid": MaskedGrid,
    "box_control": BoxControl,
    "dict_multi": DictMulti,
}
"""The bundled envs ``check-agent`` uses by default, by name."""
