"""The conformance suite: certify third-party envs, agents and trainers."""

from __future__ import annotations

from .report import CheckResult, CheckStatus, Report, clause_checks
from .traces import EV_CLAUSES, check_trace, check_trace_events

__all__ = [
    "EV_CLAUSES",
    "CheckResult",
    "CheckStatus",
    "Report",
    "check_trace",
    "check_trace_events",
    "clause_checks",
]
