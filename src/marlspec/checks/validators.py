"""The event-order validator, and the set of validators the trainer attaches."""

from __future__ import annotations

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import (
    EpisodeEnd,
    EpisodeStart,
    ExceptionInfo,
    Flush,
    ResetData,
    StepData,
    StepStart,
    TrainEnd,
    TrainStart,
)
from marlspec.trainer.hooks import Callback

from .findings import FindingLog
from .fused import StepChecks
from .order import EventOrderChecker
from .spaces import SpaceValidator, _SpaceSource
from .transitions import TransitionValidator

__all__ = ["EventOrderValidator", "default_validators"]

_Record = (
    TrainStart
    | EpisodeStart
    | ResetData
    | StepStart
    | StepData
    | EpisodeEnd
    | Flush
    | TrainEnd
    | ExceptionInfo
)


class EventOrderValidator(Callback):
    """Feeds every event to an :class:`EventOrderChecker` (EV clauses)."""

    reads = Needs.NONE  # the event and its indices only

    def __init__(self, log: FindingLog) -> None:
        self.log = log
        self.checker = EventOrderChecker()

    def _feed(self, data: _Record) -> None:
        found = self.checker.feed(data.event, data.episode, data.step)
        if found:
            self.log.report(found)

    def on_train_start(self, data: TrainStart) -> None:
        self.checker = EventOrderChecker()  # each run is checked from its start
        self._feed(data)

    def before_step(self, data: StepStart) -> None:
        if not self.checker.before_step(data.episode, data.step):  # not the steady case
            self._feed(data)

    def after_step(self, data: StepData) -> None:
        if not self.checker.after_step(data.episode, data.step):
            self._feed(data)

    on_episode_start = _feed
    on_reset = _feed
    on_episode_end = _feed
    on_flush = _feed
    on_exception = _feed

    def on_train_end(self, data: TrainEnd) -> None:
        self._feed(data)
        self.log.report(self.checker.finish())


def default_validators(
    log: FindingLog, spec: EnvSpec, env: _SpaceSource, *, fused: bool = True
) -> tuple[list[Callback], list[Callback]]:
    """Every runtime validator, as ``(listeners, guards)``.

    The event-order validator listens to what is emitted; the transition and space validators
    are guards: they check ``ResetData`` and ``StepData`` before emission, so in strict mode a
    bad record is never delivered (see :class:`~marlspec.trainer.Dispatcher`). They run fused,
    as one :class:`~marlspec.checks.fused.StepChecks` (same findings, one pass per step);
    ``fused=False`` gives the two validators themselves (what the tests compare it with).
    """
    guards: list[Callback] = (
        [StepChecks(log, spec, env)]
        if fused
        else [TransitionValidator(log), SpaceValidator(log, spec, env)]
    )
    return [EventOrderValidator(log)], guards
