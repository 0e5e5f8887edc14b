"""The search of ``check_env``: Hypothesis draws runs, each failing clause is shrunk on its own.

A failing run raises an exception class made per clause (``Violates_TC_5``...), so Hypothesis's
multiple-bug reporting keeps one shrunk example per clause. The search bounds itself: a hang or a
crash that recurs stops it at once, and once it has failed it may spend only the profile's
``shrink_runs`` and ``shrink_seconds`` (:class:`_Search`), each clause keeping the smallest
reproducer any failing run offered.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from marlspec.checks.findings import Finding

from .acting import DrawingAgent, ScriptAgent
from .interrupts import CallerInterrupt, carried
from .script import Reproducer
from .session import Session

__all__ = ["Failure", "search", "trimmed"]


class _Failed(Exception):
    """A run broke a MUST clause (one subclass per clause, so Hypothesis shrinks each apart)."""

    clause = ""

    def __init__(self, findings: tuple[Finding, ...], reproducer: Reproducer) -> None:
        self.findings = findings
        self.reproducer = reproducer
        super().__init__(f"{reproducer.clause}: {findings[0].message if findings else ''}")


class _Stopped(BaseException):
    """A run hung (TO-1), or its env process died (EXC-1) and died again on replay: stops the
    Hypothesis search at once, since every further run that hangs costs a whole timeout and
    every one that crashes a new process (each shrink attempt would). A ``BaseException``, so
    Hypothesis neither shrinks nor replays it."""

    def __init__(self, failure: _Failed) -> None:
        self.failure = failure
        super().__init__(str(failure))


_FAILURE_TYPES: dict[str, type[_Failed]] = {}


def _failure_type(clause_id: str) -> type[_Failed]:
    kind = _FAILURE_TYPES.get(clause_id)
    if kind is None:
        kind = type(f"Violates_{clause_id.replace('-', '_')}", (_Failed,), {"clause": clause_id})
        _FAILURE_TYPES[clause_id] = kind
    return kind


class _Budget(BaseException):
    """The search's budget after its first failure is spent, or every clause found failing
    already has a reproducer that cannot get shorter: stops the search, each clause keeping the
    smallest failure seen. A ``BaseException``, so Hypothesis neither shrinks nor replays it."""


def _size(repro: Reproducer) -> tuple[int, int, float]:
    """How big a reproducer is: steps, then episodes, then how far its actions are from 0."""
    return repro.steps, len(repro.episodes), _weight(repro.episodes)


def _weight(value: Any) -> float:
    if isinstance(value, Mapping):
        return sum(_weight(v) for v in value.values())
    if isinstance(value, list | tuple):
        return sum(_weight(v) for v in value)
    try:
        return float(np.abs(np.asarray(value, dtype=np.float64)).sum())
    except (TypeError, ValueError):
        return 0.0


class _Search:
    """What the search has found so far, and whether it may go on.

    Every failing run offers each clause it breaks (not only the one Hypothesis shrinks) a
    trimmed reproducer; each clause keeps the smallest (:func:`_size`). Once the search has
    failed, it may make ``shrink_runs`` more runs in ``shrink_seconds``; those runs stop at their
    first failing step. It stops at once, after the profile's ``examples`` runs, when every
    clause found has a reproducer of no step (a bug at reset: nothing to shrink).
    """

    def __init__(self, session: Session) -> None:
        self.session = session
        self.best: dict[str, _Failed] = {}
        self.first_run: int | None = None
        self.first_time = 0.0

    @property
    def shrinking(self) -> bool:
        """Whether the next run is one of the shrinking (it then stops at its first failure)."""
        return self.first_run is not None and self.session.runs >= self.session.profile.examples

    def offer(self, findings: tuple[Finding, ...], script: Reproducer, bad: list[Finding]) -> None:
        if self.first_run is None:
            self.first_run, self.first_time = self.session.runs, time.perf_counter()
        for clause_id in dict.fromkeys(f.clause for f in bad):
            failure = _failure_type(clause_id)(findings, trimmed(script, clause_id, findings))
            kept = self.best.get(clause_id)
            if kept is None or _size(failure.reproducer) < _size(kept.reproducer):
                self.best[clause_id] = failure

    def check_budget(self) -> None:
        """Raises ``_Budget`` when the search should stop."""
        if self.first_run is None:
            return
        profile, runs = self.session.profile, self.session.runs
        if (
            runs - self.first_run >= profile.shrink_runs
            or time.perf_counter() - self.first_time >= profile.shrink_seconds
        ):
            raise _Budget
        if runs >= profile.examples and all(f.reproducer.steps == 0 for f in self.best.values()):
            raise _Budget

    def kept(self, failures: list[_Failed]) -> list[_Failed]:
        """``failures`` (Hypothesis's shrunk ones), then the kept failure of every other clause."""
        found = {f.clause for f in failures}
        return failures + [f for c, f in self.best.items() if c not in found]


def search(session: Session, seed: int, progress: Callable[[str], None]) -> list[_Failed]:
    import hypothesis
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st

    profile = session.profile
    search = _Search(session)
    replay_crashes = True
    """Whether a crash is replayed (to stop the search); not after one that did not recur."""

    @hypothesis.seed(seed)
    @settings(
        max_examples=profile.examples,
        deadline=None,
        database=None,
        derandomize=False,
        report_multiple_bugs=True,
        print_blob=False,
        phases=(Phase.explicit, Phase.generate, Phase.shrink),
        suppress_health_check=list(HealthCheck),
    )
    @given(st.data())
    def prop(data: st.DataObject) -> None:
        carried(run, data, passing=(_Stopped, _Budget, hypothesis.errors.StopTest))

    def run(data: st.DataObject) -> None:
        search.check_budget()
        run_seed = data.draw(st.integers(0, 2**16), label="seed")
        rng_seed = data.draw(st.integers(0, 2**32 - 1), label="rest")
        nonlocal replay_crashes
        agent = DrawingAgent(data, profile.drawn_steps, rng_seed ^ seed)
        result = session.run(agent, run_seed, profile.episodes, stop_at_failure=search.shrinking)
        progress(f"run {session.runs}")
        if agent.draw_error is not None:  # Hypothesis's own error, not the agent's: hand it back
            raise agent.draw_error
        findings, script = result.findings, result.script
        bad = session.failing(findings)
        if not bad:
            # the determinism runs replay the most varied passing run, not the first (which
            # Hypothesis draws all zeros): an env random only on some actions shows it there
            kept = session.passing_script
            if kept is None or _variety(script) > _variety(kept):
                session.passing_script = script
            return
        clause_id = bad[0].clause
        if session.any_script is None and not result.crashed:
            session.any_script = script  # for the determinism runs: not one that crashes
        failure = _failure_type(clause_id)(findings, trimmed(script, clause_id, findings))
        search.offer(findings, script, bad)
        if any(f.clause == "TO-1" for f in bad):
            raise _Stopped(_failure_type("TO-1")(findings, trimmed(script, "TO-1", findings)))
        if result.crashed and replay_crashes and any(f.clause == "EXC-1" for f in bad):
            crash = _failure_type("EXC-1")(findings, trimmed(script, "EXC-1", findings))
            if _crashes_again(session, crash.reproducer):
                raise _Stopped(crash)
            replay_crashes = False  # a crash that does not recur: let Hypothesis shrink it
        raise failure

    return _searched(prop, search, session, hypothesis.errors.Flaky)


def _searched(
    prop: Callable[[], None], search: _Search, session: Session, flaky: type[Exception]
) -> list[_Failed]:
    """Run the search ``prop``; the failures it keeps (the caller's interrupt is raised)."""
    try:
        prop()
    except CallerInterrupt as interrupted:
        raise interrupted.error from None
    except _Stopped as stopped:
        clause_id = stopped.failure.clause
        session.hung = clause_id == "TO-1"
        return search.kept([stopped.failure])
    except _Budget:
        return search.kept([])
    except _Failed as failure:
        return search.kept([failure])
    except flaky:  # the env did not repeat itself (a crash that did not recur)
        return search.kept([])
    except BaseExceptionGroup as group:  # several clauses, each shrunk on its own
        return search.kept(_group_failures(group, flaky))
    return search.kept([])


def _group_failures(
    group: BaseExceptionGroup[BaseException], flaky: type[Exception]
) -> list[_Failed]:
    """The failures of a multiple-bug report (a clause Hypothesis found flaky keeps the
    failure the search kept). Anything else in the group is a real error: raised."""
    leaves = _leaves(group)
    others = [e for e in leaves if not isinstance(e, _Failed | flaky)]
    if others:
        raise others[0] from group
    return [e for e in leaves if isinstance(e, _Failed)]


def _crashes_again(session: Session, repro: Reproducer) -> bool:
    """Whether replaying ``repro`` kills the env process again."""
    agent = ScriptAgent(repro.episodes, stop_at_end=True)
    return session.run(agent, repro.seed, len(repro.episodes)).crashed


def _leaves(group: BaseExceptionGroup[BaseException]) -> list[BaseException]:
    out: list[BaseException] = []
    for e in group.exceptions:
        out += _leaves(e) if isinstance(e, BaseExceptionGroup) else [e]
    return out


def trimmed(script: Reproducer, clause_id: str, findings: tuple[Finding, ...]) -> Reproducer:
    """The script up to the step where ``clause_id`` is first found (whole if unknown).

    A finding with an episode but no step was found at that episode's reset: the episode is
    kept with no step (a bug at reset has a reproducer of no step), so the replay still runs
    its reset; likewise an episode that failed before any action was asked for.
    """
    episodes = script.episodes
    first = next((f for f in findings if f.clause == clause_id), None)
    if first is not None and first.episode is not None:
        kept = list(episodes[: first.episode + 1])
        kept += [()] * (first.episode + 1 - len(kept))
        kept[-1] = kept[-1][: first.step + 1] if first.step is not None else ()
        episodes = tuple(kept)
    return Reproducer(script.target, script.seed, episodes, clause_id, script.max_steps)


Failure = _Failed
"""A clause's failure: its findings (of the run it comes from) and its reproducer."""


def _variety(script: Reproducer) -> tuple[int, int]:
    """How varied a script's actions are: distinct (agent, action) pairs, then steps."""
    pairs: set[tuple[str, str]] = set()
    steps = 0
    for episode in script.episodes:
        steps += len(episode)
        for joint in episode:
            pairs.update((agent, repr(action)) for agent, action in joint.items())
    return len(pairs), steps
