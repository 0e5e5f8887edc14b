"""The trainer's internal wrapper of an exception with the place it arose."""

from __future__ import annotations

from marlspec.contracts.events import Phase, Source

__all__ = ["Failure"]


class Failure(Exception):
    """An exception with the phase and component it arose in (internal to the trainer)."""

    def __init__(self, phase: Phase, source: Source, error: BaseException) -> None:
        self.phase = phase
        self.source = source
        self.error = error
        super().__init__(repr(error))
