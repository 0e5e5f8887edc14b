"""The agent check's clauses judged from a finished run (in the child, next to the agent).

EXC-2 and AG-2 from what the agent raised (also after the run: :func:`guarded`), AG-3 and AG-4
from the probe's timings, AG-6 from the threads and processes left running, AG-7 from a second
fresh agent and AG-8 from a fresh agent loaded with the agent's state. AG-1, SP-4, AG-5 and
AG-2 for spaces are checked during the run, by :class:`~.agent_probe.Probe`.
"""

from __future__ import annotations

import copy
import dataclasses
import dis
import os
import threading
from collections.abc import Callable
from collections.abc import Set as AbstractSet
from types import CodeType, TracebackType
from typing import Any

from marlspec._clock import Clock
from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding
from marlspec.contracts.events import Source
from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.errors import ReadOnlyError
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback

from . import proctree
from .agent_probe import Probe, ScheduledFault, kept_answer
from .agent_timing import percentile
from .raw_threads import unnamed_threads
from .targets import EnvFactoryFailed

__all__ = [
    "GRACE_S",
    "MAX_EPISODES",
    "MIN_LATENCY_SAMPLES",
    "EnoughSamples",
    "child_processes",
    "determinism_findings",
    "few_samples",
    "guarded",
    "is_refused_write",
    "latency_findings",
    "later_checks",
    "leftover_findings",
    "raised_findings",
    "reload_findings",
]

GRACE_S = 2.0
"""How long the agent's threads and processes may outlive ``on_train_end`` (AG-6)."""


_NUMPY_WRITES = frozenset(
    {
        "STORE_SUBSCR",  # obs[0] = x
        "STORE_SLICE",  # obs[1:] = x (3.12)
        "DELETE_SUBSCR",
        "BINARY_OP",  # obs += x
        "CALL",  # obs.fill(x), np.copyto(obs, x), ufunc(..., out=obs)
        "CALL_FUNCTION_EX",  # numpy's own wrappers: np.clip(obs, out=obs)
        "CALL_KW",  # 3.13
    }
)
"""The instructions at which numpy refuses a write into a read-only array (none is a raise)."""

_REFUSE_CODE = getattr(ReadOnlyDict._refuse, "__code__", None)
"""The code of every ``ReadOnlyDict`` mutator."""


def _innermost(err: BaseException) -> TracebackType | None:
    tb = err.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb


def _instruction(code: CodeType, offset: int) -> str | None:
    for instruction in dis.get_instructions(code):
        if instruction.offset == offset:
            return instruction.opname
    return None


def is_refused_write(err: BaseException) -> bool:
    """Whether ``err`` is a write into a frozen input refused where it happened (AG-2).

    Decided by where the exception was raised, never by its message alone, so an exception the
    agent raises itself (``raise ValueError("assignment destination is read-only")``, a
    ``KeyError('read-only')``) stays EXC-2:

    * a ``ReadOnlyDict`` mutator raised it (the innermost frame is that mutator's code, and the
      refused mapping is a ``ReadOnlyDict``);
    * a frozen marlspec record's (``StepData``, ``ActionRequest``...) ``__setattr__`` or
      ``__delattr__`` raised ``FrozenInstanceError``;
    * numpy refused a write into a read-only array: a plain ``ValueError`` of numpy's wording,
      raised from C while the innermost Python frame executed a store, an in-place operator or
      a call, not a ``raise`` statement.
    """
    tb = _innermost(err)
    if tb is None:
        return False
    frame = tb.tb_frame
    if frame.f_code is _REFUSE_CODE:
        target = frame.f_locals.get("self")
        return isinstance(err, ReadOnlyError) and isinstance(target, ReadOnlyDict)
    if isinstance(err, dataclasses.FrozenInstanceError):
        owner = type(frame.f_locals.get("self")).__module__
        return frame.f_code.co_name in ("__setattr__", "__delattr__") and owner.startswith(
            "marlspec."
        )
    if type(err) is not ValueError or not str(err).endswith(" is read-only"):
        return False
    return _instruction(frame.f_code, tb.tb_lasti) in _NUMPY_WRITES


def child_processes() -> set[int]:
    """Pids of the live children of this process (Linux /proc; empty elsewhere)."""
    return proctree.live_children(os.getpid())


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
            if is_refused_write(info.error):
                message = f"the agent tried to modify an input it was given: {f.message}"
                found.append(Finding("AG-2", f"[{env_name}] {message}", f.episode, f.step))
            else:
                found.append(Finding("EXC-2", f"[{env_name}] {f.message}", f.episode, f.step))
    for call, episode, step, error, _ in probe.raised:
        if id(error) in reported:
            continue  # reported above (in the child an interrupt is the agent's too)
        clause = "AG-2" if is_refused_write(error) else "EXC-2"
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


MIN_LATENCY_SAMPLES = 200
"""``get_action`` calls (and hook intervals) per env before AG-3/AG-4 may pass: a p99 of fewer
is the largest value or next to it, and an agent slow on 1 call in 50 passes 43 calls by chance
(with 200 calls, it is slow 4 times and the p99 sees it)."""

MAX_EPISODES = 100
"""Episodes per env at most while the run gathers ``MIN_LATENCY_SAMPLES`` calls."""


class EnoughSamples(Callback):
    """Ends the run after ``episodes`` episodes once the probe has ``MIN_LATENCY_SAMPLES``
    calls, or once AG-3 or AG-4 already fails (so run the trainer for ``cap`` episodes): the
    default check is sized by the p99 it claims, not by a fixed number of episodes."""

    def __init__(self, probe: Probe, episodes: int, budget_s: float) -> None:
        self.probe = probe
        self.episodes = episodes
        self.budget_s = budget_s
        self.cap = max(episodes, MAX_EPISODES)
        self._control: Any = None

    def on_train_start(self, data: Any) -> None:
        self._control = data.control

    def on_episode_end(self, data: Any) -> None:
        if data.episode + 1 < self.episodes or self._control is None:
            return
        probe, budget = self.probe, self.budget_s
        if (
            len(probe.act_s) >= MIN_LATENCY_SAMPLES
            or percentile(probe.act_s, 0.99) > budget
            or percentile(probe.hook_s, 0.99) > budget
        ):
            self._control.request_stop("enough get_action calls for the p99 of AG-3 and AG-4")


def few_samples(probe: Probe) -> str | None:
    """Why AG-3 and AG-4 cannot pass on this env (too few calls for a p99), if they cannot."""
    calls = len(probe.act_s)
    if calls >= MIN_LATENCY_SAMPLES:
        return None
    return (
        f"not exercised: not enough samples, {calls} get_action call(s) in "
        f"{MAX_EPISODES} episodes at most; a p99 needs {MIN_LATENCY_SAMPLES}"
    )


def latency_findings(
    probe: Probe, budget_s: float, env_name: str
) -> tuple[list[Finding], dict[str, Any]]:
    """AG-3 and AG-4 from the probe's timings, and the latencies the report gives (ms)."""
    findings: list[Finding] = []
    p50, p99 = percentile(probe.act_s, 0.5), percentile(probe.act_s, 0.99)
    h50, h99 = percentile(probe.hook_s, 0.5), percentile(probe.hook_s, 0.99)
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
    threads_before: set[threading.Thread],
    children_before: set[int],
    env_name: str,
    unnamed_before: AbstractSet[int] = frozenset(),
) -> list[Finding]:
    """AG-6: threads (those ``threading`` knows, and those started through ``_thread``
    (:func:`unnamed_threads`) but ``unnamed_before``) and child processes still running after a
    grace period.

    Nothing is left only when two looks 50 ms apart see nothing running and the same ended
    children: a process that keeps replacing itself (fork, the parent exits) is missed by a
    look now and then, in the moment between its parent's exit and its own adoption, but it
    leaves a new ended child (a zombie of this subreaper) every time.
    """
    deadline = Clock.now() + GRACE_S  # the clocks as marlspec loaded them, not the agent's
    quiet: set[int] | None = None  # the ended children of the last look that saw nothing run
    first: set[int] | None = None  # those of the first look
    while True:
        threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        live, ended = proctree.children(os.getpid())
        children = live - children_before
        unnamed = unnamed_threads() - unnamed_before
        first = ended if first is None else first
        busy = bool(threads or children or unnamed)
        if not busy and quiet == ended:
            return []
        if Clock.now() > deadline:
            break
        quiet = None if busy else ended
        Clock.sleep(0.05)  # bounded grace period for the agent's own shutdown (not test sync)
    parts = [", ".join(t.name for t in threads)] if threads else []
    if unnamed:
        parts.append(f"{len(unnamed)} thread(s) started with _thread.start_new_thread")
    if children:
        parts.append(f"child pids {sorted(children)}")
    elif not busy:  # the last look missed it, the ended children show it went on
        parts.append(
            f"child processes that keep replacing themselves ({len(ended - first)} ended "
            "during the grace period, new ones started)"
        )
    names = "; ".join(parts)
    return [
        Finding("AG-6", f"[{env_name}] still running {GRACE_S:g} s after on_train_end: {names}")
    ]


def _refusal_or_raise(error: BaseException) -> str:
    return "AG-2" if is_refused_write(error) else "EXC-2"


class _Stopped(Exception):
    """A check after the run could not be completed; its findings say why."""

    def __init__(self, findings: list[Finding]) -> None:
        super().__init__(findings[0].message)
        self.findings = findings


def guarded(
    phase: str, env_name: str, run: Callable[[], list[Finding]]
) -> tuple[list[Finding], str | None]:
    """``run()``'s findings and ``None``; or, when it raises, its findings and why the clause
    it was for is not judged.

    The checks after the run (determinism, reload) call the agent and its factory again: an
    exception there is the agent's finding (EXC-2, or AG-2), and the findings made before it are
    kept. The env factory failing there (:class:`EnvFactoryFailed`) is the env's: no finding.
    """
    try:
        return run(), None
    except _Stopped as stopped:
        clauses = sorted({f.clause for f in stopped.findings})
        return stopped.findings, f"see {', '.join(clauses)}"
    except EnvFactoryFailed as err:
        return [], str(err)
    except BaseException as err:  # the agent's (its factory's) exception, whatever it is
        message = f"[{env_name}] the {phase} check stopped: {type(err).__name__}: {err}"
        clause = _refusal_or_raise(err)
        return [Finding(clause, message)], f"see {clause}"


def _first_difference(
    env_name: str, mine: tuple[int, int, Any] | None, theirs: tuple[int, int, Any] | None
) -> Finding:
    """AG-7 where the first agent's answer and the fresh one's differ (``None``: that run had
    ended, so a run that stops early differs at its first missing answer)."""
    ended = "nothing (its run had ended)"
    first = ended if mine is None else repr(mine[2])
    fresh = ended if theirs is None else repr(theirs[2])
    episode, step = (mine or theirs or (None, None))[:2]
    return Finding(
        "AG-7",
        f"[{env_name}] declared deterministic, but a fresh agent chose {fresh} where the first "
        f"chose {first}",
        episode,
        step,
    )


def determinism_findings(
    probe: Probe,
    fresh: Any,
    build: Callable[[], Any],
    seed: int,
    episodes: int,
    env_name: str,
    notify: Callable[[tuple[Any, ...]], None],
    refused: frozenset[tuple[int | None, int | None]] = frozenset(),
) -> list[Finding]:
    """AG-7: a fresh agent, same env and seed, same actions.

    The first run's answers in the determinism run's ``episodes`` (the first run may have run
    more) are compared with the fresh agent's one by one, and a run that ended before the other
    is a difference at its first missing answer. What the fresh agent raised, and the answers
    the trainer refused (TC-1), that the first did not at the same call (``refused``: where the
    first run had TC-1) are reported too (EXC-2, AG-2, TC-1); when such a failure comes no later
    than the first difference, it explains the difference and AG-7 is not judged.
    """
    from marlspec.trainer.trainer import Trainer

    again = Probe(fresh, notify, env_name, probe.action_spaces)
    summary = Trainer(
        build, again, validation=None, max_steps=200, recoverable=(ScheduledFault,)
    ).run(episodes=episodes, seed=seed, raise_on_failure=False)
    failures: list[tuple[int, Finding]] = []  # (answers before it, finding)
    seen = {(call, ep, st, type(err)) for call, ep, st, err, _ in probe.raised}
    for call, episode, step, error, at in again.raised:
        if (call, episode, step, type(error)) in seen:
            continue
        seen.add((call, episode, step, type(error)))
        message = (
            f"[{env_name}] in the determinism run (a fresh agent, same seed), agent raised "
            f"{type(error).__name__}: {error} in {call}"
        )
        failures.append((at, Finding(_refusal_or_raise(error), message, episode, step)))
    answered: list[tuple[int | None, int | None]] = [(ep, st) for ep, st, _ in again.actions]
    for f in summary.findings:
        if f.clause != "TC-1" or (f.episode, f.step) in refused:
            continue
        at = answered.index((f.episode, f.step)) if (f.episode, f.step) in answered else 0
        message = f"[{env_name}] in the determinism run (a fresh agent, same seed): {f.message}"
        failures.append((at, Finding("TC-1", message, f.episode, f.step, f.agent)))
    found = [f for _, f in failures]
    explained = min((at for at, _ in failures), default=None)
    first = [entry for entry in probe.actions if entry[0] < episodes]
    for index in range(max(len(first), len(again.actions))):
        mine = first[index] if index < len(first) else None
        theirs = again.actions[index] if index < len(again.actions) else None
        if mine is not None and theirs is not None and values_equal(mine[2], theirs[2]):
            continue
        if explained is not None and index >= explained:
            break  # the fresh agent's failure (reported) is where it differs
        found.append(_first_difference(env_name, mine, theirs))
        return found
    if found:  # the fresh agent failed where the first did not: only a part was compared
        raise _Stopped(found)
    return found


def reload_findings(
    agent: Any,
    clone: Any,
    requests: list[ActionRequest],
    env_name: str,
    notify: Callable[[tuple[Any, ...]], None],
) -> list[Finding]:
    """AG-8: a fresh agent loaded with the agent's state answers alike.

    An exception of either agent is an EXC-2 (AG-2) finding at the call that raised it, and
    stops the check (:func:`guarded`).
    """
    call: tuple[str, int | None, int | None] = ("state_dict", None, None)
    try:
        notify(("call", *call))
        state = copy.deepcopy(agent.state_dict())
        call = ("load_state_dict", None, None)
        notify(("call", *call))
        clone.load_state_dict(state)
        for request in requests[-64:]:
            call = ("get_action", request.episode, request.step)
            notify(("call", *call))
            # each frozen before the other acts: two agents may share one output buffer
            mine = kept_answer(dict(agent.get_action(request)))
            theirs = kept_answer(dict(clone.get_action(request)))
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
    except Exception as err:
        name, episode, step = call
        raise _Stopped(
            [
                Finding(
                    _refusal_or_raise(err),
                    f"[{env_name}] in the reload check, {type(err).__name__}: {err} in {name} "
                    "(of the agent or of the fresh agent loaded with its state)",
                    episode,
                    step,
                )
            ]
        ) from err
    return []


def later_checks(
    agent: Any,
    probe: Probe,
    fresh_agent: Callable[[], Any],
    build: Callable[[], Any],
    run: tuple[int, int],
    env_name: str,
    notify: Callable[[tuple[Any, ...]], None],
    exercised: dict[str, bool],
    refused: frozenset[tuple[int | None, int | None]] = frozenset(),
) -> tuple[list[Finding], dict[str, str]]:
    """AG-7 and AG-8, each guarded (:func:`guarded`); sets ``exercised`` for both
    (``refused``: where the run had TC-1, see :func:`determinism_findings`).

    Returns the findings and, for a clause whose check stopped, why it is not judged.
    """
    seed, episodes = run
    found: list[Finding] = []
    not_judged: dict[str, str] = {}
    notify(("call", "its deterministic attribute", None, None))  # the agent's: it may hang
    exercised["AG-7"] = bool(getattr(agent, "deterministic", False))
    has_state = callable(getattr(agent, "state_dict", None)) and callable(
        getattr(agent, "load_state_dict", None)
    )
    notify(("done",))
    if exercised["AG-7"]:
        notify(("phase", "determinism"))
        more, why = guarded(
            "determinism",
            env_name,
            lambda: determinism_findings(
                probe, fresh_agent(), build, seed, episodes, env_name, notify, refused
            ),
        )
        found += more
        exercised["AG-7"] = why is None
        if why is not None:
            not_judged["AG-7"] = f"not judged: the determinism run stopped ({why})"
    exercised["AG-8"] = has_state and bool(probe.requests)
    if exercised["AG-8"]:
        notify(("phase", "reload"))
        more, why = guarded(
            "reload",
            env_name,
            lambda: reload_findings(agent, fresh_agent(), probe.requests, env_name, notify),
        )
        found += more
        exercised["AG-8"] = why is None
        if why is not None:
            not_judged["AG-8"] = f"not judged: the reload check stopped ({why})"
    return found, not_judged
