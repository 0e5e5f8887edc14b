"""Errors of the replay and recording package.

A bag that breaks a BAG clause (unreadable, a mapping that names what the bag does not hold, no
step to replay) raises :class:`~marlspec.errors.ContractViolation` with BAG findings: the data is
the component at fault, and ``marlspec replay`` reports it (exit 1). :class:`ReplayError` is for
everything that stops a replay before a bag is even looked at: a missing path, a file that is not
a bag at all, an invalid mapping file, rosbags not installed (exit 2).
"""

from __future__ import annotations

import os
from pathlib import Path

from marlspec.errors import ContractViolation, MarlspecError

__all__ = ["EpisodeCut", "NotARecording", "ReplayError", "missing_path"]


class ReplayError(MarlspecError):
    """A replay or recording could not start: bad path, bad mapping, missing dependency."""


def missing_path(path: Path) -> ReplayError:
    """The error for a ``path`` that does not exist, saying why: not there, a link whose
    target is not, a loop of links, a folder this user may not enter."""
    try:
        os.stat(path)
    except OSError as err:
        why = (err.strerror or "no such file or directory").lower()
        if os.path.islink(path) and not os.path.lexists(os.path.realpath(path)):
            why = f"a link to {os.readlink(path)!r}, which does not exist"
        return ReplayError(f"{path}: {why}")
    return ReplayError(f"{path}: no such file or directory")  # gone and back: say the usual


class EpisodeCut(MarlspecError):
    """A recorded episode has no further step: the original trainer cut it here.

    Raised by :class:`~marlspec.replay.RosbagReplayEnv` in ``exact`` mode, at the step (or the
    reset) the recording lacks because the original run ended the episode without every agent
    being done (a step limit, a stop, a failure, or the recording was killed). The replay driver
    treats it as recoverable, so the replayed StepData stream is exactly the recorded one.

    Attributes:
        episode: the episode index.
        step: the step the recording lacks (``None`` for a missing reset).
        reason: how the original episode ended (``"step_limit"``, ``"failed"``, ..., or
            ``"cut"`` when the recording itself ends there).
    """

    def __init__(self, episode: int, step: int | None, reason: str) -> None:
        self.episode = episode
        self.step = step
        self.reason = reason
        where = "the reset" if step is None else f"step {step}"
        super().__init__(
            f"the recording has no {where} of episode {episode} (the original episode ended: "
            f"{reason})"
        )


class NotARecording(ContractViolation):
    """The bag lacks the recorder's topics: a BAG-2 finding, or a usage error when the user
    gave no mapping and the bag was taken for a recording."""
