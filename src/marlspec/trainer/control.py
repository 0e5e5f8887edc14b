"""RunControl: the explicit way for a listener to stop a run."""

from __future__ import annotations

__all__ = ["RunControl"]


class RunControl:
    """Handed to listeners in ``on_train_start`` (``data.control``) and kept by the trainer.

    ``request_stop`` never interrupts a step: the trainer finishes the current step, closes the
    episode (``on_episode_end`` with reason ``stopped``, ``on_flush``) and ends the run.
    """

    __slots__ = ("reason", "stop_requested")

    def __init__(self) -> None:
        self.stop_requested = False
        self.reason: str | None = None

    def request_stop(self, reason: str = "requested") -> None:
        """Ask the trainer to end the run after the current step."""
        if not self.stop_requested:
            self.stop_requested = True
            self.reason = reason
