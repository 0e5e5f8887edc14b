"""Checkers derived from the spec; each reports findings with clause IDs."""

from __future__ import annotations

from .compare import values_equal
from .determinism import (
    EpisodeRecorder,
    Recording,
    check_determinism,
    compare_recordings,
    first_difference,
    holds_random_generator,
)
from .exceptions import exception_findings
from .findings import Finding, FindingLog, Mode
from .order import Automaton, EventOrderChecker, compile_grammar
from .spaces import SpaceValidator
from .transitions import (
    TransitionValidator,
    joint_action_findings,
    outcome_findings,
    reward_findings,
)
from .validators import EventOrderValidator, default_validators

__all__ = [
    "Automaton",
    "EpisodeRecorder",
    "EventOrderChecker",
    "EventOrderValidator",
    "Finding",
    "FindingLog",
    "Mode",
    "Recording",
    "SpaceValidator",
    "TransitionValidator",
    "check_determinism",
    "compare_recordings",
    "compile_grammar",
    "default_validators",
    "exception_findings",
    "first_difference",
    "holds_random_generator",
    "joint_action_findings",
    "outcome_findings",
    "reward_findings",
    "values_equal",
]
