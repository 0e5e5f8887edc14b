"""check_trace: certify any trainer (RLlib, a custom loop) from the event trace it wrote.

The trace is read line by line and its findings are grouped as they come
(:class:`~.report.FindingGroups`), so a trace of any size is checked in bounded memory and a bug
repeated at every step is one finding with its count. After an order violation (EV-1, EV-2, or
EV-3 for events after ``on_train_end``) the rest of the trace has no meaning: the clauses that
had no finding by then are reported as ``skip`` (not checked), never as ``pass``.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import IO

from marlspec.checks.findings import Finding
from marlspec.checks.order import EventOrderChecker
from marlspec.spec.clauses import CLAUSES, Family
from marlspec.traces.format import iter_trace

from .report import CheckResult, CheckStatus, FindingGroup, FindingGroups, Report

__all__ = ["EV_CLAUSES", "check_trace", "check_trace_events"]

EV_CLAUSES: tuple[str, ...] = tuple(c for c in CLAUSES if CLAUSES[c].family is Family.EV)
"""The clauses a trace is checked against."""

_Record = tuple[str, int | None, int | None, int]
"""``(event, episode, step, line)``."""


def check_trace_events(
    events: list[tuple[str, int | None, int | None]], *, target: str = "<events>"
) -> Report:
    """Check ``(event, episode, step)`` triples (line numbers are their 1-based positions)."""
    return _check(((e, ep, st, n) for n, (e, ep, st) in enumerate(events, start=1)), target)


def check_trace(source: str | Path | IO[str]) -> Report:
    """Check a JSON Lines trace file against the EV clauses, streaming it.

    Returns:
        A report with the findings grouped (each group with its count, first and last line).

    Raises:
        TraceFormatError: for a line that is not valid JSON, has fields of the wrong type, or is
            too long or too deeply nested to be a trace record.
        OSError: when the file cannot be read.
    """
    name = str(source) if isinstance(source, str | Path) else getattr(source, "name", "<stream>")
    records = ((r.event, r.episode, r.step, r.line) for r in iter_trace(source))
    return _check(records, name)


def _check(records: Iterable[_Record], target: str) -> Report:
    checker = EventOrderChecker()
    groups = FindingGroups()
    count = 0
    last_line: int | None = None
    for event, episode, step, line in records:
        count += 1
        last_line = line
        found = checker.feed(event, episode, step, line=line)
        if found:
            groups.extend(found)
    stopped = checker.stopped
    groups.extend(Finding(f.clause, f.message, line=last_line) for f in checker.finish())
    grouped = groups.groups()
    return Report(
        target, (), _ev_checks(grouped, stopped, count), meta={"events": count}, groups=grouped
    )


def _ev_checks(
    groups: tuple[FindingGroup, ...], stopped: Finding | None, events: int
) -> tuple[CheckResult, ...]:
    failed = {g.clause for g in groups}
    if stopped is not None:
        where = f"line {stopped.line}" if stopped.line is not None else "the start"
        unchecked = f"not checked: the {stopped.clause} violation at {where} ends the check"
    elif events == 0:
        unchecked = "not checked: the trace has no events"
    else:
        unchecked = ""
    rows = []
    for cid in EV_CLAUSES:
        if cid in failed:
            rows.append(CheckResult(cid, CheckStatus.FAIL, CLAUSES[cid].title))
        elif unchecked:
            rows.append(CheckResult(cid, CheckStatus.SKIP, unchecked))
        else:
            rows.append(CheckResult(cid, CheckStatus.PASS, CLAUSES[cid].title))
    return tuple(rows)
