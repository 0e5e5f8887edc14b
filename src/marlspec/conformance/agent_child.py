"""The child side of ``check_agent``: host the agent under test, one env after another.

``python -m marlspec.conformance.agent_child FD LOG AGENT SEED EPISODES BUDGET_S NAME=TARGET...``
(started through :class:`~.child.Child`) runs the agent on each env through the same trainer and
validators as in training, sends a message before and after every agent call (so the parent can
bound it) and sends back each env's findings, exercised clauses and latencies (and, where the
agent declares determinism, the trace of its actions). With ``--rerun AGENT SEED EPISODES
NAME=TARGET...`` it runs only the determinism run and sends each env's trace
(:mod:`.agent_rerun`: the parent starts it with another ``PYTHONHASHSEED``).
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from marlspec.checks.findings import Finding
from marlspec.errors import LoadError

from .agent_clauses import (
    EnoughSamples,
    child_processes,
    few_samples,
    latency_findings,
    later_checks,
    leftover_findings,
    raised_findings,
)
from .agent_probe import FaultyAdapter, Probe, ScheduledFault, SpaceWatch
from .agent_rerun import action_trace, rerun_one_env
from .child import attach
from .raw_threads import unnamed_threads, watch

__all__ = ["check_one_env"]


def check_one_env(
    agent_target: str,
    factory: Any,
    make_env: Callable[[], Any],
    env_name: str,
    seed: int,
    episodes: int,
    budget_s: float,
    notify: Callable[[tuple[Any, ...]], None],
    at_import: tuple[set[threading.Thread], set[int], set[int]] = (set(), set(), set()),
) -> dict[str, Any]:
    """Run the agent on one env in this (child) process; return what was found.

    ``factory`` is what ``agent_target`` names (a class or factory: see ``agent_from``) and
    ``make_env`` the env's factory, both resolved by :func:`_load` in this process;
    ``at_import``: the threads and child processes importing the agent's target started (and
    the idents of those it started through ``_thread``), which are the agent's (AG-6) though
    they began before this check.
    """
    from marlspec.trainer.agent import agent_view
    from marlspec.trainer.trainer import Trainer

    from .targets import adapted_env, agent_from

    def build() -> Any:
        return FaultyAdapter(adapted_env(make_env, env_name))

    spec = build().spec  # the env's own spaces: SP-4 checks against them, agents get copies
    watch = SpaceWatch(env_name)
    changed: list[Finding] = []  # AG-2: the factory changed the spaces it was given

    def fresh_agent() -> Any:
        handed = agent_view(spec)
        watch.add_spec("in the EnvSpec given to the agent factory", handed)
        notify(("call", "the agent factory", None, None))
        agent = agent_from(factory, agent_target, handed, instance=False)
        notify(("done",))
        changed.extend(watch.changes("the agent factory", None, None))
        return agent

    threads_before = set(threading.enumerate()) - at_import[0]
    children_before = child_processes() - at_import[1]
    unnamed_before = unnamed_threads() - at_import[2]
    agent = fresh_agent()
    probe = Probe(agent, notify, env_name, spec.action_spaces, watch)
    enough = EnoughSamples(probe, episodes, budget_s)
    trainer = Trainer(
        build,
        probe,
        [enough],
        validation="collect",
        max_steps=200,
        recoverable=(ScheduledFault,),
    )
    notify(("phase", "run"))
    summary = trainer.run(episodes=enough.cap, seed=seed, raise_on_failure=False)
    trainer.close()
    findings = changed + probe.findings + raised_findings(probe, summary, env_name)
    for f in summary.findings:
        if f.clause == "TC-1":  # SP-4: the probe checked every action before the env saw it
            findings.append(
                Finding(f.clause, f"[{env_name}] {f.message}", f.episode, f.step, f.agent)
            )
    timing, latency = latency_findings(probe, budget_s, env_name)
    findings += timing
    few = few_samples(probe)
    notify(("phase", "leftovers"))
    findings += leftover_findings(threads_before, children_before, env_name, unnamed_before)
    exercised = {
        "AG-1": probe.masks_seen,
        "AG-5": probe.flushes_checked > 0,
        "EXC-2": probe.exceptions_seen > 0,
    }
    notify(("findings", env_name, findings))  # kept, whatever the checks below do
    changed.clear()
    refused = frozenset((f.episode, f.step) for f in summary.findings if f.clause == "TC-1")
    findings, not_judged = later_checks(
        agent, probe, fresh_agent, build, (seed, episodes), env_name, notify, exercised, refused
    )
    for clause_id in ("AG-3", "AG-4"):
        if few and not any(f.clause == clause_id for f in timing):
            exercised[clause_id] = False  # a p99 from too few calls is no pass
            not_judged.setdefault(clause_id, few)
    if not probe.act_s:  # the agent stopped the run before its first action: nothing judged
        for clause_id in ("TC-1", "SP-4", "AG-2", "AG-7"):
            if not any(f.clause == clause_id for f in findings + probe.findings):
                exercised[clause_id] = False
                not_judged.setdefault(
                    clause_id, "not exercised: get_action was never called on this env"
                )
    result = {
        "findings": changed + findings,
        "exercised": exercised,
        "not_judged": not_judged,
        "latency_ms": latency,
        "steps": summary.steps,
    }
    if exercised.get("AG-7") and not any(f.clause == "AG-7" for f in findings):
        _add_trace(result, probe, episodes, notify)  # the parent compares it (agent_rerun)
    return result


def _add_trace(
    result: dict[str, Any],
    probe: Probe,
    episodes: int,
    notify: Callable[[tuple[Any, ...]], None],
) -> None:
    """The trace of the determinism run's episodes, for the parent to compare with a second
    process's (:mod:`.agent_rerun`); AG-7 not judged when the agent's actions cannot be shown."""
    notify(("call", "repr() of its actions", None, None))  # the agent's objects: may hang
    try:
        result["trace"] = action_trace(probe, episodes)
    except Exception as err:  # the agent's action objects: their repr raised
        result["exercised"]["AG-7"] = False
        result["not_judged"]["AG-7"] = (
            f"not judged: its actions cannot be compared across processes ({err})"
        )
    notify(("done",))


def _absolute(target: str) -> str:
    """``target`` with a relative file path made absolute (a module target as it is)."""
    location, sep, attr = target.rpartition(":") if ":" in target else (target, "", "")
    if location.endswith(".py") or "/" in location or "\\" in location:
        return f"{Path(location).absolute()}{sep}{attr}"
    return target


def _load(
    agent_target: str, envs: list[tuple[str, str]], notify: Callable[[tuple[Any, ...]], None]
) -> tuple[Any, dict[str, Callable[[], Any]], tuple[set[threading.Thread], set[int], set[int]]]:
    """Resolve the agent target and each env target here, in the child, telling the parent
    before each import (``("load", target)``, so it bounds each by the timeout) and when all
    are done (``("loaded",)``). Also returns the threads and child processes that importing
    the agent's target started (AG-6 counts them as the agent's).

    Raises:
        LoadError: a target cannot be loaded (whatever it raised while imported).
    """
    # ours (and the PettingZoo and Gymnasium they import) before the targets' bounds start
    from marlspec.envs import references as _references  # noqa: F401
    from marlspec.trainer import trainer as _trainer  # noqa: F401

    from .targets import env_factory, load_in_child, load_target

    # the env paths as the user gave them, relative to the directory the check started in: the
    # agent's module may change directory when imported
    located = [(name, target, _absolute(target)) for name, target in envs]
    threads, children, unnamed = set(threading.enumerate()), child_processes(), unnamed_threads()
    notify(("load", agent_target))
    factory = load_in_child(agent_target, load_target)
    started = (
        set(threading.enumerate()) - threads,
        child_processes() - children,
        unnamed_threads() - unnamed,
    )
    makers: dict[str, Callable[[], Any]] = {}
    for name, target, path in located:
        notify(("load", target))

        def at_path(_target: str, path: str = path) -> Callable[[], Any]:
            return env_factory(path)

        makers[name] = load_in_child(target, at_path)
    notify(("loaded",))
    return factory, makers, started


def _rerun_main(conn: Any, rest: list[str]) -> None:
    """``--rerun AGENT SEED EPISODES NAME=TARGET...``: the determinism run only (AG-7 across
    processes: the parent starts this child with another ``PYTHONHASHSEED``)."""
    agent_target, seed, episodes = rest[0], int(rest[1]), int(rest[2])
    envs = [(name, target) for name, _, target in (item.partition("=") for item in rest[3:])]
    try:
        factory, makers, _ = _load(agent_target, envs, conn.send)
    except LoadError as err:
        conn.send(("load-error", str(err)))
        return
    for name, _ in envs:
        conn.send(("env", name))
        try:
            trace = rerun_one_env(
                agent_target, factory, makers[name], name, seed, episodes, conn.send
            )
        except BaseException as err:  # in the child: the agent's or the env's, whatever it is
            conn.send(("error", name, f"{type(err).__name__}: {err}"))
            continue
        conn.send(("trace", name, trace))
    conn.send(("finished",))


def _child_main(argv: list[str]) -> None:
    conn, rest = attach(argv)
    watch()  # before any agent code: raw threads' idents kept from their start (AG-6)
    if rest[:1] == ["--rerun"]:
        _rerun_main(conn, rest[1:])
        return
    agent_target, seed, episodes, budget_s = rest[0], int(rest[1]), int(rest[2]), float(rest[3])
    envs = [(name, target) for name, _, target in (item.partition("=") for item in rest[4:])]
    try:
        factory, makers, at_import = _load(agent_target, envs, conn.send)
    except LoadError as err:
        conn.send(("load-error", str(err)))
        return
    for name, _ in envs:
        conn.send(("env", name))
        try:
            result = check_one_env(
                agent_target,
                factory,
                makers[name],
                name,
                seed,
                episodes,
                budget_s,
                conn.send,
                at_import,
            )
        except LoadError as err:
            conn.send(("load-error", str(err)))
            return
        except BaseException as err:  # in the child: the agent's or the env's, whatever it is
            conn.send(("error", name, f"{type(err).__name__}: {err}"))
            continue
        conn.send(("result", name, result))
    conn.send(("finished",))


if __name__ == "__main__":
    _child_main(sys.argv[1:])
