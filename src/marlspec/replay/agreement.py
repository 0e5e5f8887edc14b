"""AgreementMeter: how far an agent's actions are from the logged ones (evaluation mode)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from marlspec.contracts.records import AgentId, StepData, TrainStart
from marlspec.trainer.hooks import Callback

from .env import BagStep

__all__ = ["AgentAgreement", "AgreementMeter"]


@dataclass(frozen=True, slots=True)
class AgentAgreement:
    """One agent's agreement with the logged actions.

    Attributes:
        steps: steps compared (steps with a logged action).
        agreed: steps whose action equals the logged one (arrays: every component within
            ``atol``).
        mean_abs_error: the mean over steps of the mean absolute difference per component
            (numeric actions only; ``None`` when no numeric action was compared).
    """

    steps: int
    agreed: int
    mean_abs_error: float | None

    @property
    def rate(self) -> float:
        """``agreed / steps`` (0.0 when nothing was compared)."""
        return self.agreed / self.steps if self.steps else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "agreed": self.agreed,
            "rate": self.rate,
            "mean_abs_error": self.mean_abs_error,
        }


def _numeric(value: Any) -> np.ndarray | None:
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, int | float | np.number | np.ndarray):
        array = np.asarray(value, dtype=np.float64)
        return array
    return None


class AgreementMeter(Callback):
    """Compares each step's actions with the :class:`BagStep` logged actions.

    Args:
        atol: absolute tolerance under which numeric actions agree.
    """

    def __init__(self, atol: float = 1e-6) -> None:
        self.atol = atol
        self._steps: dict[AgentId, int] = {}
        self._agreed: dict[AgentId, int] = {}
        self._error: dict[AgentId, float] = {}
        self._numeric: dict[AgentId, int] = {}

    def on_train_start(self, data: TrainStart) -> None:
        self._steps, self._agreed, self._error, self._numeric = {}, {}, {}, {}

    def after_step(self, data: StepData) -> None:
        bag = data.extras.get(BagStep)
        if bag is None:
            return
        for agent in data.agents:
            if agent not in bag.logged_actions:
                continue
            taken, logged = data.actions[agent], bag.logged_actions[agent]
            self._steps[agent] = self._steps.get(agent, 0) + 1
            a, b = _numeric(taken), _numeric(logged)
            if a is not None and b is not None and a.shape == b.shape:
                diff = np.abs(a - b)
                agree = bool(np.all(diff <= self.atol))
                self._error[agent] = self._error.get(agent, 0.0) + float(
                    diff.mean() if diff.size else 0.0
                )
                self._numeric[agent] = self._numeric.get(agent, 0) + 1
            else:
                agree = bool(np.array_equal(np.asarray(taken), np.asarray(logged)))
            self._agreed[agent] = self._agreed.get(agent, 0) + int(agree)

    def results(self) -> dict[AgentId, AgentAgreement]:
        """Per agent, in the order agents were first compared."""
        return {
            agent: AgentAgreement(
                steps,
                self._agreed.get(agent, 0),
                self._error[agent] / self._numeric[agent] if self._numeric.get(agent) else None,
            )
            for agent, steps in self._steps.items()
        }
