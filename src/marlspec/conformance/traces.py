"""check_trace: certify any trainer (RLlib, a custom loop) from the event trace it wrote."""

from __future__ import annotations

from pathlib import Path
from typing import IO

from marlspec.checks.findings import Finding
from marlspec.checks.order import EventOrderChecker
from marlspec.spec.clauses import CLAUSES, Family
from marlspec.traces.format import iter_trace

from .report import Report, clause_checks

__all__ = ["EV_CLAUSES", "check_trace", "check_trace_events"]

EV_CLAUSES: tuple[str, ...] = tuple(c for c in CLAUSES if CLAUSES[c].family is Family.EV)
"""The clauses a trace is checked against."""


def check_trace_events(
    events: list[tuple[str, int | None, int | None]], *, target: str = "<events>"
) -> Report:
    """Check ``(event, episode, step)`` triples (line numbers are their 1-based positions)."""
    checker = EventOrderChecker()
    findings: list[Finding] = []
    for number, (event, episode, step) in enumerate(events, start=1):
        findings += checker.feed(event, episode, step, line=number)
    findings += checker.finish()
    return Report(
        target, tuple(findings), clause_checks(EV_CLAUSES, findings), meta={"events": len(events)}
    )


def check_trace(source: str | Path | IO[str]) -> Report:
    """Check a JSON Lines trace file against the EV clauses.

    Returns:
        A report with the findings, each with the line it was found at.

    Raises:
        TraceFormatError: for a line that is not valid JSON or has fields of the wrong type.
        OSError: when the file cannot be read.
    """
    checker = EventOrderChecker()
    findings: list[Finding] = []
    count = 0
    last_line: int | None = None
    for record in iter_trace(source):
        count += 1
        last_line = record.line
        findings += checker.feed(record.event, record.episode, record.step, line=record.line)
    tail = [Finding(f.clause, f.message, line=last_line) for f in checker.finish()]
    findings += tail
    name = str(source) if isinstance(source, str | Path) else getattr(source, "name", "<stream>")
    return Report(
        name, tuple(findings), clause_checks(EV_CLAUSES, findings), meta={"events": count}
    )
