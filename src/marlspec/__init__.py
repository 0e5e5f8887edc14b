"""marlspec: verifiable multi-agent RL training.

An event-driven trainer that emits a deterministic event order and builds typed transitions, a
normative spec with clause IDs, and checkers derived from it. ``import marlspec`` needs neither
rclpy, rosbags nor torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from marlspec import _lazy
from marlspec.version import __version__

if TYPE_CHECKING:
    from .agents import RandomAgent
    from .checks import Finding, FindingLog, Mode
    from .conformance import Report, check_trace
    from .contracts import (
        AgentId,
        EndReason,
        EnvSpec,
        EpisodeEnd,
        EpisodeStart,
        Event,
        ExceptionInfo,
        Extras,
        Flush,
        Needs,
        ResetData,
        RunStatus,
        StepData,
        StepStart,
        TrainEnd,
        TrainStart,
    )
    from .errors import (
        ContractViolation,
        LoadError,
        MarlspecError,
        NotCapturedError,
        SpecError,
        StepTimeout,
        TraceFormatError,
    )
    from .spec import SPEC_VERSION
    from .traces import EventDigest, TraceRecorder
    from .trainer import ActionRequest, Agent, Callback, RunControl, RunSummary, Trainer


def __getattr__(name: str) -> Any:  # the names above, and subpackages, on first use
    return _lazy.resolve(__name__, name, submodules=True)


def __dir__() -> list[str]:
    return _lazy.names(__name__)


__all__ = [
    "SPEC_VERSION",
    "ActionRequest",
    "Agent",
    "AgentId",
    "Callback",
    "ContractViolation",
    "EndReason",
    "EnvSpec",
    "EpisodeEnd",
    "EpisodeStart",
    "Event",
    "EventDigest",
    "ExceptionInfo",
    "Extras",
    "Finding",
    "FindingLog",
    "Flush",
    "LoadError",
    "MarlspecError",
    "Mode",
    "Needs",
    "NotCapturedError",
    "RandomAgent",
    "Report",
    "ResetData",
    "RunControl",
    "RunStatus",
    "RunSummary",
    "SpecError",
    "StepData",
    "StepStart",
    "StepTimeout",
    "TraceFormatError",
    "TraceRecorder",
    "TrainEnd",
    "TrainStart",
    "Trainer",
    "__version__",
    "check_trace",
]
