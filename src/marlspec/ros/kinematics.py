"""Kinematics of the built-in sim: differential-drive robots in a walled square arena.

Pure numpy, no ROS: one :class:`Arena` holds every robot's pose and integrates one commit at a
time. Velocities are clipped to TurtleBot3 Burger limits; a robot cannot leave the arena (its
centre stays ``radius`` from every wall); two robots that would overlap are pushed apart along
the line between their centres until they touch (both stop moving into each other).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_ANGULAR", "MAX_LINEAR", "ROBOT_RADIUS", "Arena", "Pose"]

MAX_LINEAR = 0.22
"""TurtleBot3 Burger top speed, m/s."""
MAX_ANGULAR = 2.84
"""TurtleBot3 Burger top turn rate, rad/s."""
ROBOT_RADIUS = 0.105
"""Half the Burger's footprint diagonal, m (used for walls and robot-robot contact)."""


@dataclass(frozen=True, slots=True)
class Pose:
    """One robot's state after a commit: position (m), heading (rad), applied velocities."""

    x: float
    y: float
    yaw: float
    v: float
    w: float


class Arena:
    """``n`` robots in a ``size`` x ``size`` m arena centred on the origin.

    Args:
        n: number of robots.
        size: side of the arena in metres.
        radius: robot radius in metres.
    """

    def __init__(self, n: int, size: float = 3.0, radius: float = ROBOT_RADIUS) -> None:
        if n < 1 or size <= 4 * radius:
            raise ValueError(f"need n >= 1 robots and an arena wider than 4 radii, got {n}, {size}")
        self.n = n
        self.size = size
        self.radius = radius
        self.limit = size / 2 - radius
        self.xy = np.zeros((n, 2))
        self.yaw = np.zeros(n)
        self.vel = np.zeros((n, 2))

    def reset(self, rng: np.random.Generator) -> None:
        """Place the robots at random, at least ``2 radius + 0.2`` m apart, standing still."""
        low, high = -self.limit + 0.1, self.limit - 0.1
        spacing = 2 * self.radius + 0.2
        placed: list[np.ndarray] = []
        while len(placed) < self.n:
            candidate = rng.uniform(low, high, size=2)
            if all(np.hypot(*(candidate - p)) >= spacing for p in placed):
                placed.append(candidate)
        self.xy = np.array(placed)
        self.yaw = rng.uniform(-math.pi, math.pi, size=self.n)
        self.vel = np.zeros((self.n, 2))

    def step(self, commands: np.ndarray, dt: float) -> None:
        """Integrate one commit of ``dt`` seconds with ``commands[i] = (v, w)`` per robot."""
        v = np.clip(commands[:, 0], -MAX_LINEAR, MAX_LINEAR)
        w = np.clip(commands[:, 1], -MAX_ANGULAR, MAX_ANGULAR)
        mid = self.yaw + 0.5 * w * dt
        self.xy = self.xy + dt * np.stack([v * np.cos(mid), v * np.sin(mid)], axis=1)
        self.yaw = (self.yaw + w * dt + math.pi) % (2 * math.pi) - math.pi
        self.xy = np.clip(self.xy, -self.limit, self.limit)
        self._separate()
        self.vel = np.stack([v, w], axis=1)

    def _separate(self) -> None:
        contact = 2 * self.radius
        for _ in range(4):  # a few passes settle chains of contacts
            moved = False
            for i in range(self.n):
                for j in range(i + 1, self.n):
                    gap = self.xy[j] - self.xy[i]
                    dist = float(np.hypot(*gap))
                    if dist >= contact:
                        continue
                    direction = gap / dist if dist > 1e-9 else np.array([1.0, 0.0])
                    push = 0.5 * (contact - dist) * direction
                    self.xy[i] -= push
                    self.xy[j] += push
                    moved = True
            self.xy = np.clip(self.xy, -self.limit, self.limit)
            if not moved:
                return

    def pose(self, i: int) -> Pose:
        """Robot ``i``'s pose and the velocities applied in the last commit."""
        return Pose(
            float(self.xy[i, 0]),
            float(self.xy[i, 1]),
            float(self.yaw[i]),
            float(self.vel[i, 0]),
            float(self.vel[i, 1]),
        )
