"""What the trainer captures for its subscribers, and the records it builds from that.

The trainer asks every subscriber what it reads (:func:`~marlspec.trainer.hooks.needs_handed`)
and captures the union: the adapter is told (``capture``), and every record is built with the
parts nobody declared set to ``NOT_CAPTURED``, whatever the adapter captured, so a listener
gets the same record from every adapter. Records are built with positional builders that skip
the frozen dataclass ``__init__`` (:mod:`marlspec.contracts.builders`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from marlspec.contracts.builders import builder
from marlspec.contracts.needs import NOT_CAPTURED, Needs
from marlspec.contracts.records import AgentId, ResetData, StepData, StepStart
from marlspec.envs import ResetOutcome, StepOutcome

from .hooks import needs_handed

__all__ = ["Capture"]

_reset_data = builder(ResetData)
_step_start = builder(StepStart)
_step_data = builder(StepData)


class Capture:
    """The union of what ``agents`` (who act and may listen) and ``listeners`` read.

    Attributes:
        needs: the optional parts captured.
        keeps: whether observations, infos, state and extras are captured (for the step loop,
            which builds its ``StepData`` with :attr:`step_data_builder`).
    """

    __slots__ = ("_extras", "_infos", "_obs", "_state", "keeps", "needs")

    def __init__(self, agents: Iterable[object], listeners: Iterable[object]) -> None:
        needs = Needs.NONE
        for agent in agents:
            needs |= needs_handed(agent, acts=True)
        for listener in listeners:
            needs |= needs_handed(listener)
        self.needs = needs
        self._obs = Needs.OBSERVATIONS in needs
        self._infos = Needs.INFOS in needs
        self._state = Needs.STATE in needs
        self._extras = Needs.EXTRAS in needs
        self.keeps = (self._obs, self._infos, self._state, self._extras)

    def observations(self, outcome: ResetOutcome | StepOutcome) -> Any:
        """The outcome's observations as records carry them."""
        return outcome.observations if self._obs else NOT_CAPTURED

    def infos(self, outcome: ResetOutcome | StepOutcome) -> Any:
        """The outcome's infos as records carry them."""
        return outcome.infos if self._infos else NOT_CAPTURED

    def state(self, outcome: ResetOutcome | StepOutcome) -> Any:
        """The outcome's state as records carry it."""
        return outcome.state if self._state else NOT_CAPTURED

    def reset_data(self, index: int, outcome: ResetOutcome) -> ResetData:
        """The ``ResetData`` of ``outcome``."""
        return _reset_data(
            index,
            outcome.agents,
            outcome.active,
            self.observations(outcome),
            self.infos(outcome),
            self.state(outcome),
            outcome.extras if self._extras else NOT_CAPTURED,
        )

    def step_data(
        self,
        index: int,
        step: int,
        active: tuple[AgentId, ...],
        observations: Mapping[AgentId, Any],
        actions: Mapping[AgentId, Any],
        state: Any,
        outcome: StepOutcome,
    ) -> StepData:
        """The ``StepData`` of one step (``observations`` and ``state``: as carried, before it)."""
        return _step_data(
            index,
            step,
            active,
            observations,
            actions,
            outcome.rewards,
            outcome.terminations,
            outcome.truncations,
            outcome.infos if self._infos else NOT_CAPTURED,
            outcome.observations if self._obs else NOT_CAPTURED,
            outcome.agents,
            state,
            outcome.state if self._state else NOT_CAPTURED,
            outcome.extras if self._extras else NOT_CAPTURED,
        )

    step_data_builder = staticmethod(_step_data)
    """The positional ``StepData`` builder, every field given (the parts not captured masked by
    the caller, as :meth:`step_data` does)."""

    step_start = staticmethod(_step_start)
    """The positional ``StepStart`` builder: ``(index, step, active, observations, infos)``,
    observations and infos as carried."""
