"""ReplayProgress: a status line saying how far a replay is (``marlspec replay`` on a terminal)."""

from __future__ import annotations

from collections.abc import Callable

from marlspec.contracts.records import EpisodeStart, StepData, TrainEnd, TrainStart
from marlspec.trainer.hooks import Callback

__all__ = ["ReplayProgress"]


class ReplayProgress(Callback):
    """Says how far a replay is, to ``note`` (a status line): each episode as it starts, and
    the transitions replayed every :data:`EVERY` of them."""

    EVERY = 512

    def __init__(self, note: Callable[[str], None]) -> None:
        self._note = note
        self._episode = 0
        self._steps = 0

    def on_train_start(self, data: TrainStart) -> None:
        self._steps = 0
        self._note("replaying")

    def on_episode_start(self, data: EpisodeStart) -> None:
        self._episode = data.episode
        self._tell()

    def after_step(self, data: StepData) -> None:
        self._steps += 1
        if not self._steps % self.EVERY:
            self._tell()

    def on_train_end(self, data: TrainEnd) -> None:
        self._note(f"replayed {self._steps} transition(s); checking what was replayed")

    def _tell(self) -> None:
        self._note(f"replaying episode {self._episode}, {self._steps} transition(s) so far")
