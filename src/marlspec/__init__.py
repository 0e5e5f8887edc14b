"""marlspec: verifiable multi-agent RL training.

An event-driven trainer that emits a deterministic event order and builds typed transitions, a
normative spec with clause IDs, and checkers derived from it. ``import marlspec`` needs neither
rclpy, rosbags nor torch.
"""

from __future__ import annotations

from marlspec.agents import RandomAgent
from marlspec.checks import Finding, FindingLog, Mode
from marlspec.conformance import Report, check_trace
from marlspec.contracts import (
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
from marlspec.errors import (
    ContractViolation,
    LoadError,
    MarlspecError,
    NotCapturedError,
    SpecError,
    StepTimeout,
    TraceFormatError,
)
from marlspec.spec import SPEC_VERSION
from marlspec.traces import EventDigest, TraceRecorder
from marlspec.trainer import ActionRequest, Agent, Callback, RunControl, RunSummary, Trainer
from marlspec.version import __version__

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
