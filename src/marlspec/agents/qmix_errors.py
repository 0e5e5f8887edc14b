"""The errors of the QMIX agent; importable without torch.

Each says what QMIX needs, in one line, so ``marlspec check-agent`` reports it as a load error
(exit 2) or a finding, never as a traceback.
"""

from __future__ import annotations

from marlspec.errors import LoadError, MarlspecError

__all__ = ["LearnerFailed", "QMIXInputError", "TorchUnavailable"]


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
    """The QMIX learner thread raised; the original exception is the ``__cause__``."""

    def __init__(self, error: BaseException) -> None:
        self.error = error
        super().__init__(f"the QMIX learner thread raised {type(error).__name__}: {error}")
