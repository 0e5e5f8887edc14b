"""RunControl: the explicit way for a listener to stop a run."""

from __future__ import annotations

__all__ = ["RunControl"]


class RunControl:
    """Handed to listeners in ``on_train_start`` (``data.control``) and kept by the trainer.

    ``request_stop`` never interrupts a step; it is honoured at the next step boundary. A request
    in ``on_train_start`` starts no episode; one in ``on_episode_start`` or ``on_reset`` ends the
    episode before step 0; one during a step ends the episode after that step. The episode
    closes as usual (``on_episode_end`` with reason ``stopped``, ``on_flush``), then the run ends.
    """

    __slots__ = ("reason", "stop_requested")

    def __init__(self) -> None:
        self.stop_requested = False
        self.reason: str | None = None

    def request_stop(self, reason: str = "requested") -> None:
        """Ask the trainer to end the run at the next step boundary."""
        if not self.stop_requested:
            self.stop_requested = True
            self.reason = reason
