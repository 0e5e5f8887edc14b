"""Typed contracts: events, transition records, frozen views, typed extras."""

from __future__ import annotations

from .env_spec import EnvSpec
from .events import Event, Phase, Scope, Source
from .extras import Extras
from .frozen import ReadOnlyDict, freeze, freeze_mapping
from .needs import NOT_CAPTURED, Needs
from .records import (
    AgentId,
    EndReason,
    EpisodeEnd,
    EpisodeStart,
    EventRecord,
    ExceptionInfo,
    Flush,
    ResetData,
    RunStatus,
    StepData,
    StepStart,
    TrainEnd,
    TrainStart,
)

__all__ = [
    "NOT_CAPTURED",
    "AgentId",
    "EndReason",
    "EnvSpec",
    "EpisodeEnd",
    "EpisodeStart",
    "Event",
    "EventRecord",
    "ExceptionInfo",
    "Extras",
    "Flush",
    "Needs",
    "Phase",
    "ReadOnlyDict",
    "ResetData",
    "RunStatus",
    "Scope",
    "Source",
    "StepData",
    "StepStart",
    "TrainEnd",
    "TrainStart",
    "freeze",
    "freeze_mapping",
]
