"""What the trainer keeps while it runs: the run's and the episode's state, and the returns."""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from marlspec.contracts.records import AgentId, ExceptionInfo, RunStatus

from .failure import Failure

__all__ = ["EpisodeState", "RunState", "add_returns"]


@dataclass(slots=True)
class EpisodeState:
    """What the trainer keeps about the episode it runs."""

    steps: int = 0
    failure: Failure | None = None
    failure_step: int | None = None
    reported: bool = False
    close_failure: Failure | None = None
    returns: dict[AgentId, float] = field(default_factory=dict)


@dataclass(slots=True)
class RunState:
    """What the trainer keeps about the run it runs."""

    status: RunStatus = RunStatus.COMPLETED
    primary: BaseException | None = None
    begun: int = 0
    steps: int = 0
    returns: list[Mapping[AgentId, float]] = field(default_factory=list)
    reported: list[ExceptionInfo] = field(default_factory=list)
    unreported: list[BaseException] = field(default_factory=list)


def add_returns(
    returns: dict[AgentId, float], rewards: Mapping[AgentId, Any], possible: frozenset[AgentId]
) -> None:
    """Add a step's real-number rewards of possible agents to the episode's returns (each
    return starts at 0.0 with the agent's first reward)."""
    for agent, reward in rewards.items():
        if type(reward) is float:
            if agent in possible:
                try:  # the agent has a return after its first step: one subscript, no get()
                    returns[agent] += reward
                except KeyError:
                    returns[agent] = 0.0 + reward
        elif agent in possible and (
            type(reward) in _NUMPY_REALS or isinstance(reward, numbers.Real)
        ):  # numpy's scalars by type first: an ABC test costs ten times more
            try:
                value = float(reward)
            except OverflowError:  # an int past a float's range: the sum a float reaches
                value = math.inf if reward > 0 else -math.inf
            returns[agent] = returns.get(agent, 0.0) + value


_NUMPY_REALS = frozenset({np.float64, np.float32, np.float16, np.int64, np.int32})
"""numpy scalar types that are ``numbers.Real`` (what many envs reward with)."""
