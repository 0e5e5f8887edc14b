"""The goal-reaching task: observations, rewards and terminations from robot states (no ROS).

The connector computes the task from what the graph publishes (poses), so the same task runs
against the built-in sim and against an external Gazebo world. Observation of robot ``i``
(``float32``, every entry scaled into ``[-1, 1]``)::

    [x / h, y / h, cos yaw, sin yaw, v / v_max, w / w_max, (gx - x) / L, (gy - y) / L,
     (xj - x) / L, (yj - y) / L  for every other robot j in possible_agents order,
     e / scale  for every value e of the joined topics' fields (clipped to [-1, 1])]

with ``L`` the arena side and ``h = L / 2``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
from gymnasium import spaces

from marlspec.contracts.records import AgentId

from .config import TaskConfig
from .kinematics import MAX_ANGULAR, MAX_LINEAR

__all__ = ["GoalTask", "Sample", "TaskOutcome"]


class Sample(NamedTuple):
    """One robot's state as read from one observation message."""

    commit: int
    x: float
    y: float
    yaw: float
    v: float
    w: float
    extras: tuple[float, ...] = ()
    """The fields of the robot's ``joined_topics``, in configuration order (``joined.py``)."""


class TaskOutcome(NamedTuple):
    """The task's verdict on one step, for the agents that acted."""

    observations: dict[AgentId, np.ndarray]
    rewards: dict[AgentId, float]
    terminations: dict[AgentId, bool]
    contacts: dict[AgentId, bool]


class GoalTask:
    """Per-robot goals in a square arena; collisions cost, reaching the goal ends the agent."""

    def __init__(
        self,
        config: TaskConfig,
        agents: tuple[AgentId, ...],
        extra_scales: tuple[float, ...] = (),
    ) -> None:
        if not config.actions:
            raise ValueError("the task needs at least one action in its action table")
        self.config = config
        self.agents = agents
        self.extra_scales = extra_scales
        """One divisor per value of the joined topics' fields (``JoinedTopic.scale``)."""
        self.observation_space = spaces.Box(
            -1.0, 1.0, shape=(8 + 2 * (len(agents) - 1) + len(extra_scales),), dtype=np.float32
        )
        self.action_space = spaces.Discrete(len(config.actions))
        self.goals: dict[AgentId, tuple[float, float]] = {}
        self._distance: dict[AgentId, float] = {}

    def command(self, action: object) -> tuple[float, float]:
        """``(linear, angular)`` of a discrete action.

        Raises:
            ValueError: for an action that is not an index into the action table.
        """
        try:
            index = int(action)  # type: ignore[call-overload]
        except (TypeError, ValueError):
            index = -1
        if index != action or not 0 <= index < len(self.config.actions):
            raise ValueError(
                f"an action must be an int in 0..{len(self.config.actions) - 1}, got {action!r}"
            )
        return self.config.actions[index]

    def reset(
        self, seed: int | None, samples: Mapping[AgentId, Sample]
    ) -> dict[AgentId, np.ndarray]:
        """Draw every robot's goal (seeded) and return the initial observations."""
        rng = np.random.default_rng(None if seed is None else [seed, 0x60A1])
        c = self.config
        limit = c.arena_size / 2 - c.robot_radius - c.goal_radius
        self.goals = {}
        for agent in self.agents:
            start = samples[agent]
            for _ in range(1000):
                gx, gy = rng.uniform(-limit, limit, size=2)
                if math.hypot(gx - start.x, gy - start.y) >= c.min_goal_distance:
                    break
            self.goals[agent] = (float(gx), float(gy))
        self._distance = {a: self._to_goal(a, samples[a]) for a in self.agents}
        return {a: self.observe(a, samples) for a in self.agents}

    def _to_goal(self, agent: AgentId, s: Sample) -> float:
        gx, gy = self.goals[agent]
        return math.hypot(gx - s.x, gy - s.y)

    def observe(self, agent: AgentId, samples: Mapping[AgentId, Sample]) -> np.ndarray:
        """The observation vector of ``agent`` (see the module docstring)."""
        c = self.config
        s = samples[agent]
        side, half = c.arena_size, c.arena_size / 2
        gx, gy = self.goals[agent]
        values = [
            s.x / half,
            s.y / half,
            math.cos(s.yaw),
            math.sin(s.yaw),
            s.v / MAX_LINEAR,
            s.w / MAX_ANGULAR,
            (gx - s.x) / side,
            (gy - s.y) / side,
        ]
        for other in self.agents:
            if other != agent:
                o = samples[other]
                values += [(o.x - s.x) / side, (o.y - s.y) / side]
        if len(s.extras) != len(self.extra_scales):
            raise ValueError(
                f"{agent}'s observation has {len(s.extras)} joined value(s), the task expects "
                f"{len(self.extra_scales)}"
            )
        values += [e / scale for e, scale in zip(s.extras, self.extra_scales, strict=True)]
        return np.array([-1.0 if v < -1.0 else min(v, 1.0) for v in values], dtype=np.float32)

    def contacts(self, samples: Mapping[AgentId, Sample]) -> dict[AgentId, bool]:
        """Whether each robot touches a wall or another robot."""
        c = self.config
        wall = c.arena_size / 2 - c.robot_radius - 1e-6
        touch = 2 * c.robot_radius + 1e-3
        out = {}
        for agent in self.agents:
            s = samples[agent]
            hit = abs(s.x) >= wall or abs(s.y) >= wall
            for other in self.agents:
                if not hit and other != agent:
                    o = samples[other]
                    hit = math.hypot(o.x - s.x, o.y - s.y) <= touch
            out[agent] = hit
        return out

    def step(self, active: tuple[AgentId, ...], samples: Mapping[AgentId, Sample]) -> TaskOutcome:
        """Score a step for the agents in ``active`` given every robot's current sample."""
        c = self.config
        contacts = self.contacts(samples)
        observations, rewards, terminations = {}, {}, {}
        for agent in active:
            distance = self._to_goal(agent, samples[agent])
            arrived = distance <= c.goal_radius
            reward = c.progress_reward * (self._distance[agent] - distance) - c.step_cost
            if contacts[agent]:
                reward -= c.collision_penalty
            if arrived:
                reward += c.goal_reward
            self._distance[agent] = distance
            observations[agent] = self.observe(agent, samples)
            rewards[agent] = float(reward)
            terminations[agent] = arrived
        return TaskOutcome(observations, rewards, terminations, {a: contacts[a] for a in active})
