"""The demo: random agents on the bundled Rendezvous env, every validator on, trace checked."""

from __future__ import annotations

import sys
from pathlib import Path

from marlspec.agents import RandomAgent
from marlspec.checks.findings import Mode
from marlspec.conformance.render import render_report, stderr_console
from marlspec.conformance.report import Report, clause_checks
from marlspec.conformance.traces import check_trace
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.spec.clauses import CLAUSES, Family
from marlspec.traces.recorder import EventDigest, TraceRecorder
from marlspec.trainer.trainer import Trainer

__all__ = ["RUNTIME_CLAUSES", "run_demo"]

RUNTIME_CLAUSES: tuple[str, ...] = tuple(
    c for c in CLAUSES if CLAUSES[c].family in (Family.EV, Family.TC, Family.API, Family.SP)
)
"""Clauses the runtime validators and adapters check on every run."""


def run_demo(*, episodes: int, seed: int, trace: Path, json_target: str | None = None) -> int:
    """Run, record, check; print a summary. Returns the exit code (0 pass, 1 fail)."""
    console = stderr_console()
    digest = EventDigest(data=True)
    with Trainer(
        RendezvousEnv,
        RandomAgent(),
        [TraceRecorder(trace), digest],
        validation=Mode.COLLECT,
        step_timeout=10.0,
    ) as trainer:
        summary = trainer.run(episodes=episodes, seed=seed, raise_on_failure=False)
    trace_report = check_trace(trace)
    findings = summary.findings + trace_report.findings
    report = Report(
        "demo (rendezvous_v0, RandomAgent)",
        findings,
        clause_checks(RUNTIME_CLAUSES, findings),
        meta={
            "episodes": summary.episodes,
            "steps": summary.steps,
            "status": summary.status.value,
            "event_digest": digest.hexdigest,
            "trace": str(trace),
        },
    )
    if json_target == "-":
        sys.stdout.write(report.dumps() + "\n")
    else:
        if json_target:
            Path(json_target).write_text(report.dumps() + "\n", encoding="utf-8")
        console.print(
            f"episodes: {summary.episodes}   steps: {summary.steps}   "
            f"status: {summary.status.value}"
        )
        console.print(
            f"trace: {trace} ({trace_report.meta['events']} events, "
            f"check-trace verdict: {trace_report.verdict})"
        )
        console.print(f"event digest: {digest.hexdigest[:16]}")
        console.print(f"clauses checked: {len(report.checks)} ({', '.join(RUNTIME_CLAUSES)})")
        render_report(report, console)
    ok = report.passed and summary.ok
    return 0 if ok else 1
