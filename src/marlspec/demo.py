"""The demo: random agents on the bundled Rendezvous env, every validator on, trace checked."""

from __future__ import annotations

import json
from pathlib import Path

from rich.markup import escape

from marlspec.agents import RandomAgent
from marlspec.checks.findings import Mode
from marlspec.conformance.render import render_report, stderr_console
from marlspec.conformance.report import Report, clause_checks
from marlspec.conformance.traces import check_trace
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.errors import LoadError
from marlspec.outputs import write_output, write_stdout
from marlspec.spec.clauses import CLAUSES, Family
from marlspec.traces.recorder import EventDigest, TraceRecorder
from marlspec.trainer.trainer import Trainer

__all__ = ["RUNTIME_CLAUSES", "run_demo", "run_ros_demo"]

RUNTIME_CLAUSES: tuple[str, ...] = tuple(
    c for c in CLAUSES if CLAUSES[c].family in (Family.EV, Family.TC, Family.API, Family.SP)
)
"""Clauses the runtime validators and adapters check on every run."""


def run_demo(*, episodes: int, seed: int, trace: Path, json_target: str | None = None) -> int:
    """Run, record, check; print a summary. Returns the exit code (0 pass, 1 fail).

    Raises:
        LoadError: the trace could not be written (a full disk): the command's exit 2.
    """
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
    errors = (*(info.error for info in summary.exceptions), *summary.unreported)
    failed = next((e for e in errors if isinstance(e, OSError)), None)
    if failed is not None:  # only the recorder writes: a full disk is no finding of the demo's
        raise LoadError(f"cannot write --trace {trace}: {failed.strerror or failed}")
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
        write_stdout(report.dumps() + "\n")
    else:
        if json_target is not None:
            write_output(json_target, report.dumps() + "\n")
        console.print(
            f"episodes: {summary.episodes}   steps: {summary.steps}   "
            f"status: {summary.status.value}"
        )
        console.print(
            f"trace: {escape(str(trace))} ({trace_report.meta['events']} events, "
            f"check-trace verdict: {trace_report.verdict})"
        )
        console.print(f"event digest: {digest.hexdigest[:16]}")
        console.print(f"clauses checked: {len(report.checks)} ({', '.join(RUNTIME_CLAUSES)})")
        render_report(report, console)
    ok = report.passed and summary.ok
    return 0 if ok else 1


def run_ros_demo(*, episodes: int, seed: int, csv: Path, json_target: str | None = None) -> int:
    """The kit's main job on its embedded default: certify the ROS 2 connector env with
    ``marlspec check``, then train random agents on it and summarise action_age.

    Returns the exit code (0: the env conforms and the training run completed).
    """
    from marlspec.conformance.check import check_env
    from marlspec.conformance.render import render_check_details
    from marlspec.ros import ActionAgeMetrics, demo_env

    console = stderr_console()
    quiet = json_target == "-"
    if not quiet:
        console.print(
            "certifying marlspec.ros:demo_env (3 robots at 20 Hz over FastDDS) with "
            "marlspec check --profile quick ..."
        )
    report = check_env("marlspec.ros:demo_env", seed=seed)
    if not quiet:
        render_report(report, console)
        render_check_details(report, console, saved=None)
        console.print(f"training {episodes} episodes of random agents on it ...")
    metrics = ActionAgeMetrics(csv)
    with Trainer(demo_env, RandomAgent(), [metrics], validation=Mode.COLLECT) as trainer:
        summary = trainer.run(episodes=episodes, seed=seed, raise_on_failure=False)
    metrics.close()
    ages = metrics.summary()
    if json_target is not None:  # `--json PATH` wrote nothing before: only `-` was served
        out = report.to_json()
        out["training"] = {
            "episodes": summary.episodes,
            "steps": summary.steps,
            "status": summary.status.value,
            "action_age_mean": ages.mean,
            "action_age_max": ages.max,
            "csv": str(csv),
        }

        text = json.dumps(out, indent=2) + "\n"
        if quiet:
            write_stdout(text)
        else:
            write_output(json_target, text)
    if not quiet:
        console.print(
            f"episodes: {summary.episodes}   steps: {summary.steps}   "
            f"status: {summary.status.value}   findings: {len(summary.findings)}"
        )
        console.print(str(ages))
        console.print(f"action_age per agent and step: {escape(str(csv))}")
        console.print(f"verdict: marlspec check {report.verdict.upper()}")
    return 0 if report.passed and summary.ok else 1
