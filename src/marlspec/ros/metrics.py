"""``ActionAgeMetrics``: action_age and the stability signal per agent and step, to CSV.

One row per agent per step (and one per agent after each reset, with stability ``-1``)::

    episode,step,agent,target,basis,applied,observed,action_age,stability

``step`` is empty on reset rows, as are ``basis``, ``applied`` and ``action_age``. The paper's
per-step figure is the mean of ``action_age`` over a step's agents; :meth:`summary` gives it over
the whole run.
"""

from __future__ import annotations

import csv
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from marlspec.contracts.records import ResetData, StepData, TrainEnd
from marlspec.trainer.hooks import Callback

from .commit import ActionAge, CommitMilestone, Stability

__all__ = ["CSV_COLUMNS", "ActionAgeMetrics", "ActionAgeSummary"]

CSV_COLUMNS = (
    "episode",
    "step",
    "agent",
    "target",
    "basis",
    "applied",
    "observed",
    "action_age",
    "stability",
)


@dataclass(frozen=True, slots=True)
class ActionAgeSummary:
    """action_age over a run.

    Attributes:
        steps: steps with an ``ActionAge`` payload.
        samples: agent-steps (the number of action_age values).
        mean: mean action_age over all agent-steps (``None`` without any).
        max: the largest action_age (``None`` without any).
        stability: how many agent-steps had each stability level (resets count as ``-1``).
        truncated_episodes: episodes a stability truncation ended.
    """

    steps: int
    samples: int
    mean: float | None
    max: int | None
    stability: dict[Stability, int] = field(default_factory=dict)
    truncated_episodes: int = 0

    def __str__(self) -> str:
        if self.mean is None:
            return "action_age: no steps"
        levels = ", ".join(f"{int(level)}: {self.stability.get(level, 0)}" for level in Stability)
        return (
            f"action_age: mean {self.mean:.3f}, max {self.max} over {self.samples} agent-steps "
            f"({self.steps} steps); stability counts {{{levels}}}; "
            f"episodes truncated by action_age > 8: {self.truncated_episodes}"
        )


class ActionAgeMetrics(Callback):
    """Collects the connector's action_age extras; writes them as CSV when given a path.

    Args:
        path: where to write the CSV (``None``: keep only the summary).
    """

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        self._handle: IO[str] | None = None
        self._writer: csv.DictWriter[str] | None = None
        self._steps = 0
        self._sum = 0
        self._count = 0
        self._max: int | None = None
        self._levels: Counter[Stability] = Counter()
        self._truncated: set[int] = set()

    def _write(self, row: dict[str, object]) -> None:
        if self.path is None:
            return
        if self._writer is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._handle = self.path.open("w", newline="", encoding="utf-8")
            self._writer = csv.DictWriter(self._handle, fieldnames=CSV_COLUMNS)
            self._writer.writeheader()
        self._writer.writerow(row)

    def on_reset(self, data: ResetData) -> None:
        milestone = data.extras.get(CommitMilestone)
        age = data.extras.get(ActionAge)
        if age is None:
            return
        for agent in data.agents:
            level = age.stability.get(agent, Stability.WAITING)
            self._levels[level] += 1
            self._write(
                {
                    "episode": data.episode,
                    "step": "",
                    "agent": agent,
                    "target": "" if milestone is None else milestone.target,
                    "basis": "",
                    "applied": "",
                    "observed": "" if milestone is None else milestone.observed.get(agent, ""),
                    "action_age": "",
                    "stability": int(level),
                }
            )

    def after_step(self, data: StepData) -> None:
        age = data.extras.get(ActionAge)
        if age is None:
            return
        milestone = data.extras.get(CommitMilestone)
        self._steps += 1
        for agent, value in age.age.items():
            level = age.stability[agent]
            self._sum += value
            self._count += 1
            self._max = value if self._max is None else max(self._max, value)
            self._levels[level] += 1
            if level is Stability.TRUNCATION:
                self._truncated.add(data.episode)
            self._write(
                {
                    "episode": data.episode,
                    "step": data.step,
                    "agent": agent,
                    "target": "" if milestone is None else milestone.target,
                    "basis": age.basis[agent],
                    "applied": age.applied[agent],
                    "observed": "" if milestone is None else milestone.observed.get(agent, ""),
                    "action_age": value,
                    "stability": int(level),
                }
            )

    def on_flush(self, data: object) -> None:
        if self._handle is not None:
            self._handle.flush()

    def on_train_end(self, data: TrainEnd) -> None:
        self.close()

    def close(self) -> None:
        """Close the CSV file (a later run appends a new file from scratch)."""
        handle, self._handle, self._writer = self._handle, None, None
        if handle is not None:
            handle.close()

    def summary(self) -> ActionAgeSummary:
        """action_age over everything seen so far."""
        return ActionAgeSummary(
            steps=self._steps,
            samples=self._count,
            mean=self._sum / self._count if self._count else None,
            max=self._max,
            stability=dict(self._levels),
            truncated_episodes=len(self._truncated),
        )
