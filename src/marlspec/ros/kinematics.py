"""Kinematics of the built-in sim: differential-drive robots in a walled square arena.

Pure numpy, no ROS: one :class:`Arena` holds every robot's pose and integrates one commit at a
time. Velocities are clipped to TurtleBot3 Burger limits; a robot cannot leave the arena (its
centre stays ``radius`` from every wall); two robots that would overlap are pushed apart along
the line between their centres until they touch (both stop moving into each other).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_ANGULAR", "MAX_LINEAR", "ROBOT_RADIUS", "Arena", "Pose", "placement_capacity"]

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


_PLACEMENT_DRAWS = 1000
"""Random draws per robot before a reset falls back to grid points."""


def _grid(low: float, high: float, spacing: float) -> list[np.ndarray]:
    if high < low:
        return []
    ticks = np.arange(int((high - low) // spacing) + 1) * spacing + low
    return [np.array([x, y]) for x in ticks for y in ticks]


def placement_capacity(size: float, radius: float = ROBOT_RADIUS) -> int:
    """How many robots a reset can place in an arena of side ``size`` (0 if none fits)."""
    if not size > 4 * radius:
        return 0
    limit = size / 2 - radius
    return len(_grid(-limit + 0.1, limit - 0.1, 2 * radius + 0.2))


class Arena:
    """``n`` robots in a ``size`` x ``size`` m arena centred on the origin.

    The state is kept in plain floats (a commit of a few robots is cheaper in Python than in
    numpy); ``xy``, ``yaw`` and ``vel`` read and write it as arrays.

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
        self._x = [0.0] * n
        self._y = [0.0] * n
        self._yaw = [0.0] * n
        self._v = [0.0] * n
        self._w = [0.0] * n

    @property
    def xy(self) -> np.ndarray:
        """Positions, shape ``(n, 2)`` (a copy)."""
        return np.array([self._x, self._y], dtype=np.float64).T.copy()

    @xy.setter
    def xy(self, value: np.ndarray) -> None:
        points = np.asarray(value, dtype=np.float64)
        self._x = [float(p) for p in points[:, 0]]
        self._y = [float(p) for p in points[:, 1]]

    @property
    def yaw(self) -> np.ndarray:
        """Headings in ``[-pi, pi)``, shape ``(n,)`` (a copy)."""
        return np.array(self._yaw, dtype=np.float64)

    @yaw.setter
    def yaw(self, value: np.ndarray) -> None:
        self._yaw = [float(a) for a in np.asarray(value, dtype=np.float64)]

    @property
    def vel(self) -> np.ndarray:
        """Velocities applied in the last commit, ``(v, w)`` per robot (a copy)."""
        return np.array([self._v, self._w], dtype=np.float64).T.copy()

    def reset(self, rng: np.random.Generator) -> None:
        """Place the robots at random, at least ``2 radius + 0.2`` m apart, standing still.

        Should random draws not find room (a crowded arena), the robots take shuffled points of
        a grid with that spacing instead, so a reset always ends.
        """
        low, high = -self.limit + 0.1, self.limit - 0.1
        spacing = 2 * self.radius + 0.2
        placed: list[np.ndarray] = []
        for _ in range(_PLACEMENT_DRAWS * self.n):
            if len(placed) == self.n:
                break
            candidate = rng.uniform(low, high, size=2)
            if all(np.hypot(*(candidate - p)) >= spacing for p in placed):
                placed.append(candidate)
        if len(placed) < self.n:
            grid = _grid(low, high, spacing)
            if len(grid) < self.n:
                raise ValueError(f"an arena of {self.size:g} m has no room for {self.n} robots")
            placed = [grid[i] for i in rng.permutation(len(grid))[: self.n]]
        self.xy = np.array(placed)
        self.yaw = rng.uniform(-math.pi, math.pi, size=self.n)
        self._v = [0.0] * self.n
        self._w = [0.0] * self.n

    def step(self, commands: Sequence[Sequence[float]], dt: float) -> None:
        """Integrate one commit of ``dt`` seconds with ``commands[i] = (v, w)`` per robot."""
        limit = self.limit
        for i in range(self.n):
            v = min(max(float(commands[i][0]), -MAX_LINEAR), MAX_LINEAR)
            w = min(max(float(commands[i][1]), -MAX_ANGULAR), MAX_ANGULAR)
            mid = self._yaw[i] + 0.5 * w * dt
            self._x[i] = min(max(self._x[i] + dt * v * math.cos(mid), -limit), limit)
            self._y[i] = min(max(self._y[i] + dt * v * math.sin(mid), -limit), limit)
            self._yaw[i] = (self._yaw[i] + w * dt + math.pi) % (2 * math.pi) - math.pi
            self._v[i], self._w[i] = v, w
        self._separate()

    def _separate(self) -> None:
        contact, limit = 2 * self.radius, self.limit
        x, y = self._x, self._y
        for _ in range(4):  # a few passes settle chains of contacts
            moved = False
            for i in range(self.n):
                for j in range(i + 1, self.n):
                    dx, dy = x[j] - x[i], y[j] - y[i]
                    dist = math.hypot(dx, dy)
                    if dist >= contact:
                        continue
                    ux, uy = (dx / dist, dy / dist) if dist > 1e-9 else (1.0, 0.0)
                    push = 0.5 * (contact - dist)
                    x[i], y[i] = x[i] - push * ux, y[i] - push * uy
                    x[j], y[j] = x[j] + push * ux, y[j] + push * uy
                    moved = True
            for k in range(self.n):
                x[k] = min(max(x[k], -limit), limit)
                y[k] = min(max(y[k], -limit), limit)
            if not moved:
                return

    def pose(self, i: int) -> Pose:
        """Robot ``i``'s pose and the velocities applied in the last commit."""
        return Pose(self._x[i], self._y[i], self._yaw[i], self._v[i], self._w[i])
