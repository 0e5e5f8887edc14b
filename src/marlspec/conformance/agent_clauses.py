"""The agent check's clauses judged from a finished run (in the child, next to the agent).

EXC-2 and AG-2 from what the agent raised, AG-3 and AG-4 from the probe's timings, AG-6 from
the threads and processes left running, AG-7 from a second fresh agent and AG-8 from a fresh
agent loaded with the agent's state. AG-1, SP-4 and AG-5 are checked during the run, by
:class:`~.agent_probe.Probe`.
"""

from __future__ import annotations

import copy
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding
from marlspec.contracts.events import Source
from marlspec.trainer.agent import ActionRequest

from .agent_probe import Probe, ScheduledFault

__all__ = [
    "GRACE_S",
    "child_processes",
    "determinism_findings",
    "latency_findings",
    "leftover_findings",
    "raised_findings",
    "reload_findings",
]

GRACE_S = 2.0
"""How long the agent's threads and processes may outlive ``on_train_end`` (AG-6)."""


def _is_refused_write(err: BaseException) -> bool:
    text = str(err)
    return (isinstance(err, ValueError) and "read-only" in text) or (
        isinstance(err, TypeError) and "read-only" in text
    )


def child_processes() -> set[int]:
    """Pids of the live children of this process (Linux /proc; empty elsewhere)."""
    mine, found = os.getpid(), set()
    for entry in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = entry.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if len(fields) > 2 and fields[1] == str(mine) and fields[0] != "Z":
            found.add(int(entry.parent.name))
    return found


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def raised_findings(probe: Probe, summary: Any, env_name: str) -> list[Finding]:
    """EXC-2 (or AG-2, for a refused write) for each exception the agent raised.

    Reported exceptions become findings through ``exception_findings`` (an unfreezable action
    included); the probe's own record adds those the trainer could not report (raised in
    ``on_exception`` or ``on_train_end``, or a second failure in one scope). This runs in the
    supervised child, where no interrupt comes from the user: a ``SystemExit`` or
    ``KeyboardInterrupt`` the agent raises is the agent's failure like any other exception.
    """
    from marlspec.checks.exceptions import exception_findings

    found: list[Finding] = []
    reported = set()
    for info in summary.exceptions:
        if info.source != Source.AGENT:
            continue
        reported.add(id(info.error))
        for f in exception_findings([info], interrupts=True):
            if f.clause != "EXC-2":
                continue  # a ContractViolation (TC-1) stands for its own clause
            if _is_refused_write(info.error):
                message = f"the agent tried to modify an input it was given: {f.message}"
                found.append(Finding("AG-2", f"[{env_name}] {message}", f.episode, f.step))
            else:
                found.append(Finding("EXC-2", f"[{env_name}] {f.message}", f.episode, f.step))
    for call, episode, step, error in probe.raised:
        if id(error) in reported:
            continue  # reported above
        clause = "AG-2" if _is_refused_write(error) else "EXC-2"
        found.append(
            Finding(
                clause,
                f"[{env_name}] agent raised {type(error).__name__}: {error} in {call} "
                "(not reportable through on_exception; kept in RunSummary.unreported)",
                episode,
                step,
            )
        )
    return found


def latency_findings(
    probe: Probe, budget_s: float, env_name: str
) -> tuple[list[Finding], dict[str, Any]]:
    """AG-3 and AG-4 from the probe's timings, and the latencies the report gives (ms)."""
    findings: list[Finding] = []
    p50, p99 = _percentile(probe.act_s, 0.5), _percentile(probe.act_s, 0.99)
    h50, h99 = _percentile(probe.hook_s, 0.5), _percentile(probe.hook_s, 0.99)
    if probe.act_s and p99 > budget_s:
        findings.append(
            Finding(
                "AG-3",
                f"[{env_name}] get_action p99 is {p99 * 1e3:.1f} ms, over "
                f"the {budget_s * 1e3:g} ms budget (p50 {p50 * 1e3:.1f} ms)",
            )
        )
    if probe.hook_s and h99 > budget_s:
        findings.append(
            Finding(
                "AG-4",
                f"[{env_name}] the agent's step hooks take p99 "
                f"{h99 * 1e3:.1f} ms between two actions, over the "
                f"{budget_s * 1e3:g} ms budget: learn in a background thread",
            )
        )
    latency = {
        "get_action_p50": round(p50 * 1e3, 3),
        "get_action_p99": round(p99 * 1e3, 3),
        "hooks_p50": round(h50 * 1e3, 3),
        "hooks_p99": round(h99 * 1e3, 3),
        "actions": len(probe.act_s),
    }
    return findings, latency


def leftover_findings(
    threads_before: set[threading.Thread], children_before: set[int], env_name: str
) -> list[Finding]:
    """AG-6: threads and child processes still running after a grace period."""
    deadline = time.monotonic() + GRACE_S
    while True:
        threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        children = child_processes() - children_before
        if not (threads or children) or time.monotonic() > deadline:
            break
        time.sleep(0.05)  # bounded grace period for the agent's own shutdown (not test sync)
    if not (threads or children):
        return []
    names = ", ".join(t.name for t in threads) + (
        f"; child pids {sorted(children)}" if children else ""
    )
    return [
        Finding("AG-6", f"[{env_name}] still running {GRACE_S:g} s after on_train_end: {names}")
    ]


def determinism_findings(
    probe: Probe,
    fresh: Any,
    build: Callable[[], Any],
    seed: int,
    episodes: int,
    env_name: str,
    notify: Callable[[tuple[Any, ...]], None],
) -> list[Finding]:
    """AG-7: a fresh agent, same env and seed, same actions."""
    from marlspec.trainer.trainer import Trainer

    again = Probe(fresh, notify, env_name)
    Trainer(build, again, validation=None, max_steps=200, recoverable=(ScheduledFault,)).run(
        episodes=episodes, seed=seed, raise_on_failure=False
    )
    for (ep, st, first), (_, _, second) in zip(probe.actions, again.actions, strict=False):
        if not values_equal(first, second):
            return [
                Finding(
                    "AG-7",
                    f"[{env_name}] declared deterministic, but a fresh agent "
                    f"chose {second!r} where the first chose {first!r}",
                    ep,
                    st,
                )
            ]
    return []


def reload_findings(
    agent: Any,
    clone: Any,
    requests: list[ActionRequest],
    env_name: str,
    notify: Callable[[tuple[Any, ...]], None],
) -> list[Finding]:
    """AG-8: a fresh agent loaded with the agent's state answers alike."""
    notify(("call", "state_dict", None, None))
    clone.load_state_dict(copy.deepcopy(agent.state_dict()))
    for request in requests[-64:]:
        notify(("call", "get_action", request.episode, request.step))
        mine, theirs = dict(agent.get_action(request)), dict(clone.get_action(request))
        if not values_equal(mine, theirs):
            return [
                Finding(
                    "AG-8",
                    f"[{env_name}] a fresh agent loaded with state_dict() chose "
                    f"{theirs!r} where the agent chose {mine!r}",
                    request.episode,
                    request.step,
                )
            ]
    return []
