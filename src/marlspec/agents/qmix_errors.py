"""The errors of the QMIX agent; importable without torch.

Each says what QMIX needs, in one line, so ``marlspec check-agent`` reports it as a load error
(exit 2) or a finding, never as a traceback.
"""

from __future__ import annotations

from marlspec.errors import LoadError, MarlspecError

__all__ = ["LearnerDied", "LearnerFailed", "QMIXInputError", "TorchUnavailable"]


class TorchUnavailable(LoadError):
    """torch cannot be imported: the QMIX agent needs it."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(
            f"the QMIX agent needs torch, which is not importable ({reason}): "
            "install marlspec[torch] (the CPU build: pip install torch==2.13.0)"
        )


class QMIXInputError(MarlspecError, ValueError):
    """The env gives QMIX something it cannot learn from (the message says what it needs)."""


class LearnerFailed(MarlspecError):
    """The QMIX learner (thread or process) raised or died; the original exception (or a
    :class:`LearnerDied`) is the ``__cause__``."""

    def __init__(self, error: BaseException) -> None:
        self.error = error
        super().__init__(f"the QMIX learner failed: {type(error).__name__}: {error}")


class LearnerDied(MarlspecError):
    """The ``process`` placement's learner process ended without being asked to.

    Attributes:
        returncode: its exit status (negative: the signal that killed it), ``None`` if unknown.
    """

    def __init__(self, returncode: int | None, how: str | None = None) -> None:
        self.returncode = returncode
        if how is None:
            if returncode is not None and returncode < 0:
                how = f"was killed by signal {-returncode}"
            elif returncode is not None:
                how = f"exited with status {returncode}"
            else:
                how = "stopped answering"
        super().__init__(
            f"the QMIX learner process {how} before it was asked to stop (its updates are "
            "lost; run again, or use learner='async' to see the error in this process)"
        )
