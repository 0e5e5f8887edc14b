"""Commit indices, the commit milestone, action_age and the stability signal (pure Python).

A **commit** is one completed update cycle of the simulation: the sim integrates every robot once
and publishes every robot's state, tagged with the commit it belongs to. The tag is the message's
header stamp: commit ``k`` is stamped with sim time ``k * period`` (so a graph that offers only
sim time, such as Gazebo, is read the same way: ``commit = floor(stamp / period)``).

``action_age`` and the stability signal follow the paper (section V.B): per agent and step, the
commit at which the agent's action was applied minus the commit of the observation the action was
computed from; stability is ``-1`` while waiting for the first action, ``0`` normal, ``1`` warning
(``action_age > 1``) and ``2`` truncation (``action_age > 8``, the episode is truncated).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field

from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.records import AgentId

__all__ = [
    "TRUNCATION_AGE",
    "WARNING_AGE",
    "ActionAge",
    "CommitCodec",
    "CommitMilestone",
    "Stability",
    "stability_of",
]

WARNING_AGE = 1
"""An ``action_age`` above this is a warning (stability 1)."""
TRUNCATION_AGE = 8
"""An ``action_age`` above this truncates the episode (stability 2)."""

_NS = 1_000_000_000


@dataclass(frozen=True, slots=True)
class CommitCodec:
    """Maps a commit index to a header stamp and back.

    Attributes:
        period_ns: sim time between two commits, in nanoseconds (the sim's step ``dt``).
    """

    period_ns: int

    def __post_init__(self) -> None:
        if not isinstance(self.period_ns, int) or self.period_ns <= 0:
            raise ValueError(f"period_ns must be a positive int, got {self.period_ns!r}")

    @classmethod
    def from_seconds(cls, period: float) -> CommitCodec:
        """A codec for a period given in seconds (rounded to whole nanoseconds)."""
        return cls(round(period * _NS))

    def stamp(self, commit: int) -> tuple[int, int]:
        """``(sec, nanosec)`` of commit ``commit``."""
        ns = commit * self.period_ns
        return ns // _NS, ns % _NS

    def commit(self, sec: int, nanosec: int) -> int:
        """The commit a stamp belongs to: ``floor(stamp / period)``."""
        return (sec * _NS + nanosec) // self.period_ns


class Stability(enum.IntEnum):
    """The paper's stability signal."""

    WAITING = -1
    """No action applied yet (after a reset)."""
    NORMAL = 0
    WARNING = 1
    """``action_age > 1``: the action was computed from an observation more than a commit old."""
    TRUNCATION = 2
    """``action_age > 8``: the episode is truncated."""


def stability_of(action_age: int) -> Stability:
    """The stability signal of one agent's ``action_age``."""
    if action_age > TRUNCATION_AGE:
        return Stability.TRUNCATION
    if action_age > WARNING_AGE:
        return Stability.WARNING
    return Stability.NORMAL


def _frozen(mapping: Mapping[AgentId, int] | None) -> ReadOnlyDict[AgentId, int]:
    return mapping if isinstance(mapping, ReadOnlyDict) else ReadOnlyDict(mapping or {})


@dataclass(frozen=True, slots=True, eq=True)
class CommitMilestone:
    """The commit milestone of a reset or step (``ResetData.extras`` / ``StepData.extras``).

    Attributes:
        target: the commit every waited-for agent had to reach: for a step, one more than the
            newest commit seen when the commands were published; for a reset, the commit the
            reset produced (``-1`` when the reset service does not say).
        observed: the commit of each returned observation (every agent in the observation
            mapping of the reset or step).
    """

    target: int
    observed: Mapping[AgentId, int] = field(default_factory=ReadOnlyDict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "observed", _frozen(self.observed))

    __hash__ = None  # type: ignore[assignment]  # holds mappings


@dataclass(frozen=True, slots=True, eq=True)
class ActionAge:
    """action_age and stability of every agent that acted in a step (empty after a reset).

    Attributes:
        basis: the commit of the observation each agent's action was computed from.
        applied: the commit at which each agent's action was applied (its target commit).
        age: ``applied - basis`` per agent.
        stability: the stability signal per agent (``WAITING`` for every agent after a reset).
    """

    basis: Mapping[AgentId, int] = field(default_factory=ReadOnlyDict)
    applied: Mapping[AgentId, int] = field(default_factory=ReadOnlyDict)
    age: Mapping[AgentId, int] = field(default_factory=ReadOnlyDict)
    stability: Mapping[AgentId, Stability] = field(default_factory=ReadOnlyDict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "basis", _frozen(self.basis))
        object.__setattr__(self, "applied", _frozen(self.applied))
        object.__setattr__(self, "age", _frozen(self.age))
        stability = self.stability
        if not isinstance(stability, ReadOnlyDict):
            object.__setattr__(self, "stability", ReadOnlyDict(stability))

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def waiting(cls, agents: tuple[AgentId, ...]) -> ActionAge:
        """The payload after a reset: no action yet, every agent ``WAITING``."""
        return cls(stability=dict.fromkeys(agents, Stability.WAITING))

    @classmethod
    def measure(cls, basis: Mapping[AgentId, int], applied: Mapping[AgentId, int]) -> ActionAge:
        """The payload of a step from the basis and applied commit of each agent."""
        age = {agent: applied[agent] - basis[agent] for agent in basis}
        return cls(basis, applied, age, {a: stability_of(v) for a, v in age.items()})

    @property
    def mean(self) -> float | None:
        """The mean action_age over the agents (the paper's per-step figure), or ``None``."""
        return sum(self.age.values()) / len(self.age) if self.age else None

    @property
    def signal(self) -> Stability:
        """The step's stability signal: the worst over its agents."""
        return max(self.stability.values(), default=Stability.WAITING)
