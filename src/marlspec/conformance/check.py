"""check_env: certify an environment against the spec (the library behind ``marlspec check``).

The env runs in a child process (:mod:`.remote`); the checker drives the *same* trainer and
validators that train, with an agent whose actions Hypothesis draws from the action spaces
(masks honoured). A failing run is shrunk by Hypothesis to a minimal reproducer (seed plus the
joint action of every step). Then the determinism clauses are checked by replaying one recorded
action script on fresh and re-seeded instances. The result is a :class:`~.report.Report`.

The acting agents are in :mod:`.acting`; one run through the trainer, and what the runs
reached, in :mod:`.session`; the Hypothesis search and its budget in :mod:`.search`. This module
holds the determinism runs and the verdict.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from marlspec.checks.determinism import check_determinism
from marlspec.checks.findings import Finding
from marlspec.contracts.env_spec import EnvSpec
from marlspec.errors import (
    ContractViolation,
    EnvCrashed,
    LoadError,
    MarlspecError,
    RemoteError,
    StepTimeout,
)
from marlspec.spec.clauses import CLAUSES, Family, Level

from .acting import ScriptAgent
from .child import HASH_SEED_VAR, hash_seeds
from .det_runs import DetRuns, run_labels
from .global_random import OWN
from .interrupts import kept_interrupts
from .options import _shown, positive, whole
from .remote import EnvHost, RemoteAdapter
from .report import CheckResult, CheckStatus, Report, group_findings
from .script import Reproducer, fitted
from .search import search
from .session import NEEDS, PROFILES, Coverage, Profile, Session, call_findings
from .targets import factory_name, one_line

__all__ = [
    "ENV_CLAUSES",
    "PROFILES",
    "Profile",
    "check_env",
    "replay_reproducer",
    "replay_reproducers",
]

_NOT_ENV_CLAUSES = frozenset({"SP-4", "TO-2"})
"""Clauses of the env families that bind the agent, not the env."""

ENV_CLAUSES: tuple[str, ...] = (
    *(
        cid
        for cid, c in CLAUSES.items()
        if c.family in (Family.TC, Family.API, Family.SP, Family.DET, Family.TO)
        and cid not in _NOT_ENV_CLAUSES
    ),
    "EXC-1",
)
"""The clauses ``marlspec check`` certifies an env against (SP-4 and TO-2 are the agent's,
EXC-2/3 the agent's and callbacks', EV the trainer's)."""


def _determinism(
    session: Session,
    script: Reproducer,
    *,
    passed: bool = False,
    known: frozenset[str] = frozenset(),
) -> list[Finding]:
    """The findings of the determinism runs on ``script`` (its episodes, its seed): DET, and what
    the runs' validators and the env's child found (:mod:`.det_runs`), each marked with its run,
    but for clauses in ``known`` (the search's findings already name them).

    When two seeds give identical episodes and the env holds no random generator, nor drew
    from numpy's or ``random``'s global one (:mod:`.global_random`), DET-3 is not exercised: the
    env has nothing for a seed to change. A hang in these runs is TO-1; when
    ``script`` passed in the search (``passed``), an exception or crash replaying it with its
    own seed is a finding too (EXC-1): the env did not repeat a run it had passed.
    """

    generator = ""  # where the env draws from (asked only when two seeds gave the same)

    def holds_generator(env: RemoteAdapter) -> bool:
        nonlocal generator
        try:  # marlspec reading the env's attributes, not an env call: never the env's finding
            generator = env.random_generator()
        except (MarlspecError, RemoteError) as err:
            session.unexercised["DET-3"] = (
                f"searching the env for a random generator failed ({one_line(str(err))})"
            )
            return False
        if not generator:
            session.unexercised["DET-3"] = (
                "the env holds no random generator, nor draws from numpy's or the random "
                "module's global one"
            )
        return bool(generator)

    # instance A in a second env process with another hash seed: an env whose episodes
    # depend on hash() of a str (the order of a set of agent names) repeats itself within one
    # process, and not in its user's next program
    hash_seed = hash_seeds()[1]
    other = session.host.sibling({HASH_SEED_VAR: hash_seed})
    labels = run_labels(script.seed, hash_seed)
    runs = DetRuns(script.episodes, other.make, session.host.make, labels)

    def seen() -> list[Finding]:
        return [f for f in runs.findings if f.clause not in known]

    def closing() -> list[Finding]:  # instance A's close() in its own process, then B's
        return _closing(session, other, labels[0]) + _closing(session, session.host, "")

    try:
        found = check_determinism(
            runs.instance,
            runs.agent,
            seed=script.seed,
            episodes=len(script.episodes),
            max_steps=script.max_steps,
            holds_generator=holds_generator,
            unjudged=session.unexercised,
        )
    except StepTimeout as err:  # a hang only these runs met: whatever the input, TO-1
        return call_findings(err, "in the determinism runs") + seen() + closing()
    except (MarlspecError, RemoteError) as err:  # nothing to compare
        # (DET-3's run, under another seed, is left unjudged by check_determinism instead)
        where = "replaying a passing run in the determinism runs"
        told = passed and not runs.reported(err)  # (a contract violation's are in seen())
        return (call_findings(err, where) if told else []) + seen() + closing()
    finally:
        other.close()
    session.seen.add(Coverage.DETERMINISM)
    notes = {
        "DET-1": f" (the first instance ran in a process of its own with PYTHONHASHSEED="
        f"{hash_seed}, the second with {hash_seeds()[0]}: do episodes depend on hash() of a "
        "str, the order of a set, or on how fast the env is stepped, as a timer-driven one's do?)"
    }
    if generator not in ("", OWN):
        notes["DET-3"] = (
            f" (it draws from {generator}, which its reset(seed=...) does not seed, or seeds "
            "with a constant: draw from a generator of its own, np.random.default_rng(seed))"
        )
    found = [
        replace(f, message=f.message + notes[f.clause]) if f.clause in notes else f for f in found
    ]
    return found + seen() + closing()


def _closing(session: Session, host: EnvHost, instance: str) -> list[Finding]:
    """The ``close()`` of a determinism run's instance (``instance``, when named) that hung
    (TO-1) or raised (EXC-1) in ``host``'s process, when no run of the search reported the same
    failure: instance A's process is not the search's, and its close() may fail there only (the
    order of a set of names its resources are released in follows the hash seed)."""
    failure = host.take_close_failure()
    if failure is None or failure.message in session.close_failures:
        return []
    where = f"in the determinism runs: {instance}" if instance else "in the determinism runs"
    return [replace(failure, message=f"{failure.message} ({where})")]


def _det_script(session: Session, script: Reproducer) -> Reproducer:
    """``script`` cut or padded to the determinism check's number of episodes."""
    episodes = session.profile.det_episodes
    kept = script.episodes[:episodes] + ((),) * max(0, episodes - len(script.episodes))
    return Reproducer(script.target, script.seed, kept, max_steps=session.profile.max_steps)


def _det_reproducer(script: Reproducer, finding: Finding) -> Reproducer:
    """The determinism script, up to where ``finding`` (of a DET clause) saw the runs differ;
    whole for a finding of another clause (seen in one of the runs, which may be one that
    resets an instance again: :func:`replay_reproducer` replays such a one as those runs)."""
    episodes = script.episodes
    if CLAUSES[finding.clause].family is not Family.DET:
        return replace(script, clause=finding.clause)
    if finding.episode is not None and finding.episode < len(episodes):
        episodes = episodes[: finding.episode + 1]
        if finding.step is not None:
            episodes = (*episodes[:-1], episodes[-1][: finding.step + 1])
    return replace(script, episodes=episodes, clause=finding.clause)


def _step_before_reset(host: EnvHost) -> list[Finding]:
    """API-7: the finding when a fresh, never reset instance steps without raising."""
    try:  # building it is like building any instance: a hang, crash or raise is a finding
        host.make_fresh()
    except (StepTimeout, EnvCrashed, ContractViolation, LoadError, RemoteError) as err:
        return call_findings(err, "building a fresh instance, for API-7")
    try:
        if host.step_before_reset_raises():
            return []
    except StepTimeout as err:  # not quiet, but a hang: TO-1
        return call_findings(err, "stepping a fresh instance before reset, for API-7")
    except (EnvCrashed, RemoteError, ContractViolation):
        return []  # it did not step quietly: that is all API-7 asks
    return [
        Finding(
            "API-7",
            "step() on a fresh env that was never reset did not raise; refuse to step "
            "before reset()",
        )
    ]


def _load(host: EnvHost, name: str) -> EnvSpec:
    """Start the env's child, load the target there and build one instance (then closed):
    its spec.

    Raises:
        LoadError: one line naming the target: it cannot be imported (it raised, exited, killed
            the child or hung), building the env failed, or the adapter refused the env as
            built (API-1, API-2 on its ``possible_agents``: nothing can be run).
    """
    try:
        adapter = host.make()
        adapter.close()
        return adapter.spec
    except (StepTimeout, EnvCrashed, RemoteError) as err:
        raise LoadError(f"{name}: building the env failed: {one_line(str(err))}") from err
    except ContractViolation as err:  # refused as built: no agents, an id listed twice
        raise LoadError(f"{name}: the env breaks {one_line(str(err))}") from err
    except LoadError as err:
        message = one_line(str(err))
        raise LoadError(
            message if message.startswith(f"{name}:") else f"{name}: {message}"
        ) from err


def check_env(
    target: str | Callable[[], Any],
    *,
    profile: str | Profile = "quick",
    seed: int = 0,
    timeout: float = 10.0,
    strict: bool = False,
    progress: Callable[[str], None] | None = None,
    build_timeout: float | None = None,
) -> Report:
    """Certify an env: every env-side clause, with shrunk reproducers for failures.

    Args:
        target: an env target (``module:attr``, ``file.py:attr``, a PettingZoo module name),
            or a picklable zero-argument factory (a module-level function or class).
        profile: ``"quick"``, ``"full"`` or a :class:`Profile`.
        seed: makes the whole check reproducible.
        timeout: bound in seconds for every env call.
        strict: SHOULD clauses fail the verdict too.
        progress: called with a short status line after each run (for progress bars).
        build_timeout: bound in seconds for building an instance (by default ``timeout``, at
            least ``BUILD_TIMEOUT``, 30 s: a ROS target starts a sim and waits for its graph).

    Returns:
        The report; ``report.reproducers`` maps each failing clause to its shrunk reproducer.

    Raises:
        LoadError: the target cannot be loaded, its factory raises, or it returns no env; the
            target is neither a string nor a callable, or an option means nothing (a bound
            that is not a number of seconds above 0 and at most ``MAX_SECONDS``).
    """
    if not isinstance(target, str) and not callable(target):
        raise LoadError(
            "check_env takes a target string ('module:attr', 'file.py:attr' or a PettingZoo "
            f"module name) or a zero-argument env factory, not target={_shown(target)}"
        )
    (timeout, build_timeout), seed = _bounds(timeout, build_timeout), whole("seed", seed)
    if type(strict) is not bool:  # "no" is truthy: it would be taken as strict
        raise LoadError(f"strict must be True or False, got {strict!r}")
    if isinstance(profile, str) and profile not in PROFILES:
        raise LoadError(f"no profile {profile!r}: choose one of {', '.join(PROFILES)}")
    chosen = PROFILES[profile] if isinstance(profile, str) else _own_profile(profile)
    name = target if isinstance(target, str) else factory_name(target)
    # one hash seed for the env's process (the seed given to marlspec's own, or 1), so a check
    # that depends on it is reproducible; the determinism runs start another (_determinism)
    hashed = {HASH_SEED_VAR: hash_seeds()[0]}
    if isinstance(target, str):  # resolved in the child only: user code never runs here
        host = EnvHost(target=target, timeout=timeout, build_timeout=build_timeout, env=hashed)
    else:
        host = EnvHost(factory=target, timeout=timeout, build_timeout=build_timeout, env=hashed)
    started = time.perf_counter()
    note = progress or (lambda _msg: None)
    with host, kept_interrupts():
        _load(host, name)
        session = Session(host, name, chosen, strict)
        findings = _step_before_reset(host)
        reproducers: dict[str, Reproducer] = {}
        if strict and any(f.clause == "API-7" for f in findings):
            reproducers["API-7"] = Reproducer(name, 0, (), "API-7")
        note("checking")
        failures = search(session, seed, note)
        reproducers.update({f.reproducer.clause or "": f.reproducer for f in failures})
        for failure in failures:  # each clause's findings come from its reproducer's run
            findings += [f for f in failure.findings if f.clause == failure.clause]
        script = session.passing_script or session.any_script
        # each run of a hanging env costs a timeout; a profile may ask for no determinism runs
        if script is not None and not session.hung and chosen.det_episodes > 0:
            note("determinism")
            det_script = _det_script(session, script)
            known = frozenset(f.clause for f in (*findings, *session.warnings.values()))
            passed = script is session.passing_script
            found = _determinism(session, det_script, passed=passed, known=known)
            for finding in found:
                if finding.level is Level.MUST or strict:
                    reproducers.setdefault(finding.clause, _det_reproducer(det_script, finding))
            findings += found
        findings += session.warnings.values()
    return _report(
        name, findings, session, reproducers, strict, time.perf_counter() - started, host.spawned
    )


def _report(
    name: str,
    findings: list[Finding],
    session: Session,
    reproducers: dict[str, Reproducer],
    strict: bool,
    seconds: float,
    processes: int,
) -> Report:
    unique: dict[tuple[str, str, int | None, int | None], Finding] = {}
    for f in findings:
        unique.setdefault((f.clause, f.message, f.episode, f.step), f)
    failed = {f.clause for f in unique.values() if strict or f.level is Level.MUST}
    warned = {f.clause for f in unique.values()} - failed
    checks = []
    for cid in ENV_CLAUSES:
        missing = [n for n in NEEDS.get(cid, ()) if n not in session.seen]
        if cid in failed:
            status, detail = CheckStatus.FAIL, CLAUSES[cid].title
        elif missing and cid not in warned:
            status, detail = CheckStatus.SKIP, f"not exercised: no run reached {missing[0].value}"
        elif cid in session.unexercised and cid not in warned:
            status, detail = CheckStatus.SKIP, f"not exercised: {session.unexercised[cid]}"
        else:
            status = CheckStatus.PASS
            detail = CLAUSES[cid].title + (" (warning)" if cid in warned else "")
        checks.append(CheckResult(cid, status, detail))
    coverage = {c.name.lower(): c in session.seen for c in Coverage}
    return Report(
        name,
        (),
        tuple(checks),
        strict=strict,
        meta={
            "profile": {
                "examples": session.profile.examples,
                "episodes": session.profile.episodes,
                "max_steps": session.profile.max_steps,
                "shrink_runs": session.profile.shrink_runs,
                "shrink_seconds": session.profile.shrink_seconds,
            },
            "coverage": coverage,
            "runs": session.runs,
            "seconds": round(seconds, 2),
            "processes": processes,
        },
        reproducers=reproducers,
        groups=group_findings(unique.values()),
    )


def _bounds(timeout: object, build_timeout: object) -> tuple[float, float | None]:
    """``timeout`` and ``build_timeout`` (``None``: the default) as the bounds they give.

    Raises:
        LoadError: one is not a number of seconds above 0 and at most ``MAX_SECONDS``.
    """
    bound = positive("timeout", timeout)
    return bound, None if build_timeout is None else positive("build_timeout", build_timeout)


def _own_profile(profile: object) -> Profile:
    """A caller's :class:`Profile`, refused when it would look at nothing (a profile with no
    episode passed a failing env: every run empty, every clause "not exercised").

    Raises:
        LoadError: not a Profile, or a field out of its range.
    """
    if not isinstance(profile, Profile):
        raise LoadError(
            f"profile must be {', '.join(map(repr, PROFILES))} or a Profile, got {profile!r}"
        )
    for field, least in (("examples", 1), ("episodes", 1), ("max_steps", 1), ("drawn_steps", 0),
                         ("det_episodes", 0), ("shrink_runs", 0)):  # fmt: skip
        whole(f"profile.{field}", getattr(profile, field), least)
    seconds = profile.shrink_seconds
    if isinstance(seconds, bool) or not isinstance(seconds, int | float) or not seconds >= 0:
        raise LoadError(f"profile.shrink_seconds must be a number of at least 0, got {seconds!r}")
    return profile


def replay_reproducer(
    repro: Reproducer,
    *,
    timeout: float = 10.0,
    strict: bool | None = None,
    build_timeout: float | None = None,
) -> Report:
    """Replay a reproducer exactly (same seed, same joint actions) and report what it finds.

    A reproducer of a DET clause re-runs the determinism comparison on its script; one of
    API-7 steps a fresh instance before any reset; any other replays its run once, and when
    that run does not break its clause (nor hangs), the determinism runs on its script too:
    the check may have seen it only there (an instance reset again, the second process).

    Args:
        repro: what ``check_env`` found (``Report.reproducers``, or ``load_reproducers``).
        timeout: bound in seconds for every env call.
        strict: whether SHOULD findings fail the verdict. By default they do when the
            reproducer's own clause is a SHOULD clause (such a reproducer comes from a strict
            check: a warning has none).
        build_timeout: as for :func:`check_env`.
    """
    timeout, build_timeout = _bounds(timeout, build_timeout)
    clause_spec = CLAUSES.get(repro.clause or "")
    if strict is None:
        strict = clause_spec is not None and clause_spec.level is Level.SHOULD
    profile = Profile(
        examples=1,
        episodes=len(repro.episodes),
        max_steps=repro.max_steps or 10**6,
        drawn_steps=0,
        det_episodes=len(repro.episodes),
    )
    hashed = {HASH_SEED_VAR: hash_seeds()[0]}  # as check_env's, so DET-1 repeats
    with EnvHost(
        target=repro.target, timeout=timeout, build_timeout=build_timeout, env=hashed
    ) as host:
        repro = fitted(repro, _load(host, repro.target).action_spaces)  # the env's own ids
        session = Session(host, repro.target, profile, strict=strict)
        if repro.clause == "API-7":
            found: list[Finding] | tuple[Finding, ...] = _step_before_reset(host)
        elif clause_spec is not None and clause_spec.family is Family.DET:
            found = _determinism(session, repro)
        else:
            agent = ScriptAgent(repro.episodes, stop_at_end=True)
            found = session.run(agent, repro.seed, len(repro.episodes)).findings
            if not {repro.clause, "TO-1"} & {f.clause for f in found}:
                found = (*found, *_determinism(session, repro))
        _not_replayed(session, repro.clause)
    return _report(repro.target, list(found), session, {}, strict, 0.0, host.spawned)


def _not_replayed(session: Session, clause: str | None) -> None:
    """A replay runs one kind of thing: the clauses it did not look at are "not exercised",
    never "pass" (an API-7 reproducer's replay steps one fresh instance and passed TC-5 for an
    env with NaN rewards; any other replay passed API-7, which only the API-7 probe sees)."""
    if clause == "API-7":
        for cid in ENV_CLAUSES:
            if cid != "API-7":
                session.unexercised.setdefault(
                    cid, "an API-7 replay only steps a fresh instance, before any reset"
                )
    else:
        session.unexercised.setdefault(
            "API-7", "only an API-7 reproducer's replay steps a fresh instance before reset"
        )


def replay_reproducers(
    repros: Sequence[Reproducer],
    *,
    timeout: float = 10.0,
    strict: bool | None = None,
    build_timeout: float | None = None,
) -> Report:
    """Replay several reproducers (a ``--save-repro`` file) into one report.

    A clause fails when any replay finds it; it is skipped when every replay skipped it.

    Args:
        repros: the reproducers, in order.
        timeout: bound in seconds for every env call.
        strict: as for :func:`replay_reproducer`; by default, strict when any reproducer is of
            a SHOULD clause (the file then comes from a strict check).
        build_timeout: as for :func:`check_env`.

    Raises:
        LoadError: ``repros`` is empty (a report of nothing replayed would pass).
    """
    if not repros:
        raise LoadError("no reproducers to replay")
    timeout, build_timeout = _bounds(timeout, build_timeout)
    if strict is None:
        strict = any(
            (spec := CLAUSES.get(r.clause or "")) is not None and spec.level is Level.SHOULD
            for r in repros
        )
    reports = [
        replay_reproducer(r, timeout=timeout, strict=strict, build_timeout=build_timeout)
        for r in repros
    ]
    targets = list(dict.fromkeys(r.target for r in reports))
    checks = []
    for cid in ENV_CLAUSES:
        results = [c for r in reports for c in r.checks if c.name == cid]
        chosen = next((c for c in results if c.status is CheckStatus.FAIL), None)
        if chosen is None:
            chosen = next((c for c in results if c.status is CheckStatus.PASS), None)
        checks.append(chosen or CheckResult(cid, CheckStatus.SKIP, "not exercised: no replay"))
    coverage = {
        key: any(r.meta.get("coverage", {}).get(key, False) for r in reports)
        for key in (c.name.lower() for c in Coverage)
    }
    return Report(
        ", ".join(targets) or "(no reproducers)",
        tuple(f for r in reports for f in r.findings),
        tuple(checks),
        strict=strict,
        meta={
            "coverage": coverage,
            "runs": sum(r.meta.get("runs", 0) for r in reports),
            "seconds": 0.0,
            "processes": sum(r.meta.get("processes", 0) for r in reports),
            "replayed": len(reports),
        },
        groups=tuple(g for r in reports for g in r.groups),
    )
