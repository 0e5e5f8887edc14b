"""What the trainer captures for its subscribers, and the records it builds from that.

The trainer asks every subscriber what it reads (:func:`~marlspec.trainer.hooks.needs_handed`)
and captures the union: the adapter is told (``capture``), and every record is built by a
builder that sets the parts nobody declared to ``NOT_CAPTURED``, whatever it is passed and
whatever the adapter captured, so a listener gets the same record from every adapter and the
step loop hands its builders what it has without masking it first. Records are built with
positional builders that skip the frozen dataclass ``__init__``
(:mod:`marlspec.contracts.builders`).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Iterable
from typing import Any

from marlspec.contracts.builders import builder
from marlspec.contracts.needs import NOT_CAPTURED, Needs
from marlspec.contracts.records import ResetData, StepData, StepStart
from marlspec.envs import ResetOutcome

from .agent import ActionRequest
from .hooks import needs_handed

__all__ = ["Capture"]

_FIELDS: dict[Needs, tuple[str, ...]] = {
    Needs.OBSERVATIONS: ("observations", "next_observations"),
    Needs.INFOS: ("infos",),
    Needs.STATE: ("state", "next_state"),
    Needs.EXTRAS: ("extras",),
}
"""The record fields of each optional part (a record class has those of its own fields)."""


@functools.lru_cache(maxsize=64)
def _masked(cls: type[Any], needs: Needs) -> Callable[..., Any]:
    """The positional builder of ``cls`` whose fields outside ``needs`` are ``NOT_CAPTURED``
    (compiled once per class and needs)."""
    own = {f.name for f in dataclasses.fields(cls)}
    fixed = {
        name: NOT_CAPTURED
        for part, names in _FIELDS.items()
        if part not in needs
        for name in names
        if name in own
    }
    return builder(cls, fixed)


class Capture:
    """The union of what ``agents`` (who act and may listen) and ``listeners`` read.

    Attributes:
        needs: the optional parts captured.
        keeps: whether observations and infos are captured (the step loop restricts what it
            carries from one step to the next only then).
        step_data_builder: the positional ``StepData`` builder: every field given, the parts not
            captured set to ``NOT_CAPTURED`` whatever is passed for them.
        step_start: the same for ``StepStart``: ``(index, step, active, observations, infos)``.
        request: the same for ``ActionRequest``.
    """

    __slots__ = ("_reset_data", "keeps", "needs", "request", "step_data_builder", "step_start")

    def __init__(self, agents: Iterable[object], listeners: Iterable[object]) -> None:
        needs = Needs.NONE
        for agent in agents:
            needs |= needs_handed(agent, acts=True)
        for listener in listeners:
            needs |= needs_handed(listener)
        self.needs = needs
        self.keeps = (Needs.OBSERVATIONS in needs, Needs.INFOS in needs)
        self.step_data_builder = _masked(StepData, needs)
        self.step_start = _masked(StepStart, needs)
        self.request = _masked(ActionRequest, needs)
        self._reset_data = _masked(ResetData, needs)

    def reset_data(self, index: int, outcome: ResetOutcome) -> ResetData:
        """The ``ResetData`` of ``outcome``."""
        return self._reset_data(  # type: ignore[no-any-return]
            index,
            outcome.agents,
            outcome.active,
            outcome.observations,
            outcome.infos,
            outcome.state,
            outcome.extras,
        )
