"""check_agent: certify an agent (the library behind ``marlspec check-agent``).

The agent factory receives the env's :class:`~marlspec.contracts.EnvSpec` and returns an agent.
The whole session runs in a child interpreter (:mod:`.agent_child`, started through
:class:`~.child.Child`): the agent meets the same trainer and validators as in training, on the
given env or on each bundled reference env, while the child reports every agent call before
making it. The parent waits at most ``timeout`` seconds for each report, so an agent that hangs
is a TO-2 finding and one that crashes the process an EXC-2 finding; the checker never hangs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from marlspec._clock import Clock
from marlspec.checks.findings import Finding
from marlspec.errors import LoadError
from marlspec.spec.clauses import CLAUSES

from .agent_clauses import GRACE_S
from .agent_rerun import Trace, compare_traces
from .agent_timing import CallTimes, latency_shape
from .child import HASH_SEED_VAR, Child, ChildDied, ChildTimeout, hash_seeds
from .interrupts import kept_interrupts
from .loading import receive_loaded
from .options import positive, whole
from .report import CheckResult, CheckStatus, Report, group_findings

__all__ = ["AGENT_CLAUSES", "AgentReproducer", "check_agent"]

AGENT_CLAUSES: tuple[str, ...] = (
    "TC-1",
    "SP-4",
    "EXC-2",
    "TO-2",
    "AG-1",
    "AG-2",
    "AG-3",
    "AG-4",
    "AG-5",
    "AG-6",
    "AG-7",
    "AG-8",
)
"""The clauses ``marlspec check-agent`` certifies an agent against."""

_CHILD_MODULE = "marlspec.conformance.agent_child"
"""The module the child runs (``python -m``): it hosts the agent under test."""
_REFERENCES = "marlspec.envs.references"
_LOAD_S = 60.0
"""Bound for starting the child, importing the targets and calling the agent factory."""


@dataclass(frozen=True, slots=True)
class AgentReproducer:
    """How to see an agent failure again: the same agent, env and seed."""

    agent: str
    env: str
    seed: int
    episode: int | None
    step: int | None
    clause: str | None = None

    @property
    def steps(self) -> int:
        """Steps up to the failure (0 when unknown)."""
        return 0 if self.step is None else self.step + 1

    def command(self) -> str:
        """The shell command that replays the failing check."""
        return f"marlspec check-agent {self.agent} --env {self.env} --seed {self.seed}"

    def to_json(self) -> dict[str, Any]:
        """The JSON object in reports."""
        return {
            "agent": self.agent,
            "env": self.env,
            "seed": self.seed,
            "episode": self.episode,
            "step": self.step,
            "clause": self.clause,
            "command": self.command(),
        }

    def snippet(self) -> str:
        """A runnable Python snippet that repeats the check."""
        return (
            "from marlspec.conformance import check_agent\n"
            f"report = check_agent({self.agent!r}, env={self.env!r}, seed={self.seed})\n"
            "print(report.verdict, [f.clause for f in report.violations])\n"
        )


# -- the parent ------------------------------------------------------------------------------


@dataclass(slots=True)
class _Outcome:
    findings: list[Finding] = field(default_factory=list)
    exercised: dict[str, bool] = field(default_factory=dict)
    latency: dict[str, Any] = field(default_factory=dict)
    not_judged: dict[str, str] = field(default_factory=dict)
    """Why a clause whose check began could not be judged (its check stopped)."""
    reproducers: dict[str, AgentReproducer] = field(default_factory=dict)
    traces: dict[str, Trace] = field(default_factory=dict)
    """Per env, the first child's actions in the determinism run's episodes (AG-7)."""


def _envs(env: str | None) -> list[tuple[str, str]]:
    if env is not None:
        return [(env, env)]
    from marlspec.envs.references import REFERENCE_ENVS

    return [(name, f"{_REFERENCES}:{cls.__name__}") for name, cls in REFERENCE_ENVS.items()]


def _supervise(
    agent: str,
    envs: list[tuple[str, str]],
    seed: int,
    episodes: int,
    budget_s: float,
    timeout: float,
    out: _Outcome,
) -> None:
    """Run the child over ``envs``; after a hang or crash, go on with the next env."""
    remaining = list(envs)
    loading = max(timeout, _LOAD_S)
    while remaining:
        child = Child(
            _CHILD_MODULE,
            [
                agent,
                str(seed),
                str(episodes),
                repr(budget_s),
                *(f"{n}={t}" for n, t in remaining),
            ],
            prefix="marlspec-agent-",
            env={HASH_SEED_VAR: hash_seeds()[0]},
        )
        times = CallTimes(budget_s)
        child.start()
        current: str | None = None
        last: tuple[Any, ...] = ()
        last_call: tuple[Any, ...] = ()
        bound = loading  # the interpreter starts; then each target is imported (timeout)
        try:
            while True:
                message = receive_loaded(child, bound, timeout, shape=_message_shape)
                kind = _timed(child, message, times)[0]  # the checker's clock (AG-3, AG-4)
                if kind == "env":
                    current, last, last_call, bound = message[1], (), (), loading
                elif kind == "call":
                    last = last_call = message
                    bound = loading if message[1] == "the agent factory" else timeout
                elif kind == "done":
                    last, bound = message, timeout
                elif kind == "phase":
                    last = message
                    bound = timeout + (GRACE_S if message[1] == "leftovers" else 0.0)
                elif kind == "findings":  # an env's findings so far, kept whatever follows
                    out.findings += message[2]
                elif kind == "result":
                    _expect(child, remaining, message)  # and the env is done
                    _take_result(out, message[1], message[2])
                    current, last, bound = None, (), loading
                elif kind == "error":
                    _expect(child, remaining, message)  # and the env is done
                    out.findings.append(
                        Finding(
                            "EXC-2", f"[{message[1]}] the check of the agent failed: {message[2]}"
                        )
                    )
                elif kind == "load-error":
                    raise LoadError(message[1])
                elif kind == "finished":
                    _expect(child, remaining, message)
                    return
        except (ChildTimeout, ChildDied) as err:
            if current is None and remaining:
                current = remaining[0][0]  # it failed before it began: skip that env too
            finding = _lost_child(err, current, last, last_call, bound, child.output_tail)
            out.findings.append(finding)
            target = dict(envs).get(current or "", current or "")
            out.reproducers.setdefault(
                finding.clause,
                AgentReproducer(agent, target, seed, finding.episode, finding.step, finding.clause),
            )
            if remaining and remaining[0][0] == current:
                remaining.pop(0)
        finally:
            child.close()


def _timed(child: Child, message: tuple[Any, ...], times: CallTimes) -> tuple[Any, ...]:
    """``message``, seen by the checker's clock (:class:`CallTimes`: a result gets the
    checker's AG-3 and AG-4); the child killed when it is a lie (a call's done without its call,
    a result's impossible figures)."""
    wrong = times.take(message, Clock.now())
    if wrong is not None:
        raise ChildDied(child.kill(), f"it sent {wrong}")
    return message


_OPTIONAL_INT = (int, type(None))
_PARTS: dict[str, tuple[Any, ...]] = {
    "env": (str,),
    "call": (str, _OPTIONAL_INT, _OPTIONAL_INT),
    "done": (),
    "phase": (str,),
    "findings": (str, list),
    "result": (str, dict),
    "error": (str, str),
    "load-error": (str,),
    "finished": (),
    "trace": (str, list),
}
"""The parts of each message an agent child sends, after its kind."""
_RESULT: dict[str, type] = {
    "findings": list,
    "exercised": dict,
    "not_judged": dict,
    "latency_ms": dict,
    "steps": int,
}


def _message_shape(message: tuple[Any, ...]) -> str | None:
    """What is wrong with a message of the agent child (``None``: nothing; Child.receive)."""
    kind, parts = message[0], message[1:]
    wanted = _PARTS.get(kind)
    if wanted is None:
        return f"a message of unknown kind {kind[:40]!r}"
    if len(parts) != len(wanted) or not all(
        _part_is(p, w) for p, w in zip(parts, wanted, strict=True)
    ):
        return f"a malformed {kind!r} message"
    if kind == "findings" and not all(type(f) is Finding for f in parts[1]):
        return "findings that are not findings"
    if kind == "result":
        result = parts[1]
        for key, kind_of in _RESULT.items():
            if type(result.get(key)) is not kind_of:
                return f"a result whose {key!r} is not a {kind_of.__name__}"
        if not all(type(f) is Finding for f in result["findings"]):
            return "a result whose findings are not findings"
        if not all(type(k) is str and type(v) is bool for k, v in result["exercised"].items()):
            return "a result whose exercised clauses are not (str, bool)"
        if not all(type(k) is str and type(v) is str for k, v in result["not_judged"].items()):
            return "a result whose not-judged clauses are not (str, str)"
        if "trace" in result and not _is_trace(result["trace"]):
            return "a result whose trace is not a trace"
        return latency_shape(result["latency_ms"])  # finite times (a NaN passed any budget)
    if kind == "trace" and not _is_trace(parts[1]):
        return "a trace that is not a trace"
    return None


def _part_is(part: Any, wanted: Any) -> bool:
    """Exactly a str where a str is wanted (no subclass); else an instance, never a bool."""
    if wanted is str:
        return type(part) is str
    return isinstance(part, wanted) and type(part) is not bool


def _is_trace(trace: Any) -> bool:
    return type(trace) is list and all(
        type(entry) is tuple
        and len(entry) == 4
        and all(type(i) in (int, type(None)) for i in entry[:2])
        and all(type(t) is str for t in entry[2:])
        for entry in trace
    )


def _rerun(
    agent: str,
    envs: list[tuple[str, str]],
    seed: int,
    episodes: int,
    timeout: float,
    out: _Outcome,
) -> None:
    """AG-7 across processes: the determinism run again in a child with another hash seed,
    on each env whose first child sent a trace (:mod:`.agent_rerun`)."""
    wanted = [(name, target) for name, target in envs if name in out.traces]
    if not wanted:
        return
    hash_seed = hash_seeds()[1]
    child = Child(
        _CHILD_MODULE,
        ["--rerun", agent, str(seed), str(episodes), *(f"{n}={t}" for n, t in wanted)],
        prefix="marlspec-agent-",
        env={HASH_SEED_VAR: hash_seed},
    )
    pending = dict(wanted)
    why = f"the determinism run in a second process (PYTHONHASHSEED={hash_seed}) did not finish"
    loading = max(timeout, _LOAD_S)
    current: str | None = None
    last: tuple[Any, ...] = ()
    bound = loading
    child.start()
    try:
        while True:
            message = receive_loaded(child, bound, timeout, shape=_message_shape)
            kind = message[0]
            if kind == "env":
                current, last, bound = message[1], (), loading
            elif kind == "call":
                last = message
                bound = loading if message[1] == "the agent factory" else timeout
            elif kind == "done":
                bound = timeout
            elif kind == "trace":
                name = message[1]
                if name not in pending:
                    raise ChildDied(child.kill(), f"it sent a trace of {name[:80]!r} unasked")
                out.findings += compare_traces(name, out.traces[name], message[2], hash_seed)
                pending.pop(name)
            elif kind == "error":
                out.not_judged.setdefault("AG-7", f"[{message[1]}] not judged: {why}: {message[2]}")
            elif kind == "load-error":
                why += f": {message[1]}"
                return
            elif kind == "finished":
                return
    except (ChildTimeout, ChildDied) as err:
        out.findings.append(_lost_child(err, current, last, last, bound, child.output_tail))
    except LoadError as err:
        why += f": {err}"
    finally:
        child.close()
        for name in pending:
            out.exercised["AG-7"] = False
            out.not_judged.setdefault("AG-7", f"[{name}] not judged: {why}")


def _expect(child: Child, remaining: list[tuple[str, str]], message: tuple[Any, ...]) -> None:
    """The child's result (or error) is for the env it is checking (the first remaining,
    then taken off), and it finishes only after every env's, or it is killed: a result for
    another env, a second one, or an early "finished" is not its check's."""
    if message[0] == "finished":
        if remaining:
            names = ", ".join(name for name, _ in remaining)
            raise ChildDied(child.kill(), f"it said it had finished before the results of {names}")
        return
    if not remaining or message[1] != remaining[0][0]:
        expected = repr(remaining[0][0]) if remaining else "none"
        why = f"it sent a {message[0]} for {message[1][:80]!r} (expected: {expected})"
        raise ChildDied(child.kill(), why)
    remaining.pop(0)


def _take_result(out: _Outcome, env_name: str, result: dict[str, Any]) -> None:
    if "trace" in result:
        out.traces[env_name] = result["trace"]
    elif result["exercised"].get("AG-7") and all(f.clause != "AG-7" for f in result["findings"]):
        # AG-7 passes only on a second process's comparison, which needs the trace
        result["exercised"]["AG-7"] = False
        result["not_judged"].setdefault("AG-7", "not judged: no trace of its determinism run came")
    out.findings += result["findings"]
    out.latency[env_name] = result["latency_ms"]
    for key, value in result["exercised"].items():
        out.exercised[key] = out.exercised.get(key, False) or value
    for key, why in result.get("not_judged", {}).items():
        out.not_judged.setdefault(key, f"[{env_name}] {why}")


def _lost_child(
    err: ChildTimeout | ChildDied,
    current: str | None,
    last: tuple[Any, ...],
    last_call: tuple[Any, ...],
    bound: float,
    output: str,
) -> Finding:
    """TO-2 for an agent call that hung (TO-1 for anything else), EXC-2 for a crash."""
    where = _where(last)
    in_call = bool(last) and last[0] == "call"
    if isinstance(err, ChildTimeout):
        clause = "TO-2" if in_call else "TO-1"
        what = last[1] if in_call else "the env (or the trainer)"
        text = f"[{current}] {what} did not return within {bound:g} s{where}"
        if last and last[0] == "phase":
            text += f" (in the {last[1]} phase of the check)"
        elif not in_call and last_call:
            text += f", after the agent's {last_call[1]}{_where(last_call)} returned"
            last = last_call
        if err.where:
            text += f"; it was in {err.where}"
    else:
        clause = "EXC-2"
        tail = output.strip().splitlines()[-1:] or [""]
        text = (
            f"[{current}] the process died ({err.how}) during "
            f"{last[1] if in_call else 'the run'}{where}"
            + (f"; last output: {tail[0][:200]}" if tail[0] else "")
        )
    located = bool(last) and last[0] == "call"
    return Finding(clause, text, last[2] if located else None, last[3] if located else None)


def _where(last: tuple[Any, ...]) -> str:
    if len(last) > 3 and last[0] == "call" and last[2] is not None:
        step = "" if last[3] is None else f", step {last[3]}"
        return f" (episode {last[2]}{step})"
    return ""


def check_agent(
    agent: str,
    *,
    env: str | None = None,
    seed: int = 0,
    episodes: int = 3,
    action_budget_ms: float = 50.0,
    timeout: float = 10.0,
    strict: bool = False,
) -> Report:
    """Certify an agent factory against the AG clauses (and TC-1, SP-4, EXC-2, TO-2).

    Args:
        agent: the agent factory's target (``module:attr`` or ``file.py:attr``); it is called
            with the env's ``EnvSpec`` and returns an agent.
        env: an env target; ``None`` runs every bundled reference env.
        seed: the run seed (same seed, same check).
        episodes: episodes per env (at least 2, so that the injected fault and a second episode
            are exercised).
        action_budget_ms: the budget of AG-3 and AG-4.
        timeout: bound in seconds for each agent call (TO-2) and env call.
        strict: SHOULD findings fail the verdict too.

    Raises:
        LoadError: a target cannot be loaded, the factory raises or returns a non-agent.
    """
    for what, given in (("agent", agent), ("env", env)):
        if given is not None and not isinstance(given, str):
            raise LoadError(
                f"check_agent takes target strings ('module:attr' or 'file.py:attr'), not "
                f"{what}={given!r}: the targets are imported only in the child process"
            )
    timeout = positive("timeout", timeout)
    if type(strict) is not bool:  # "no" is truthy: it would be taken as strict
        raise LoadError(f"strict must be True or False, got {strict!r}")
    budget_ms = positive("action_budget_ms", action_budget_ms)
    seed, episodes = whole("seed", seed), whole("episodes", episodes, 1)
    out = _Outcome()  # the targets are resolved in the child only: no user code runs here
    started = Clock.now()
    envs = _envs(env)
    with kept_interrupts():  # the caller's, even where Python could not raise it
        _supervise(agent, envs, seed, max(2, episodes), budget_ms / 1e3, timeout, out)
        _rerun(agent, envs, seed, max(2, episodes), timeout, out)
    failed = {f.clause for f in out.findings}
    checks = []
    for cid in AGENT_CLAUSES:
        if cid in failed:
            checks.append(CheckResult(cid, CheckStatus.FAIL, CLAUSES[cid].title))
        elif not out.exercised.get(cid, cid not in _NOT_EXERCISED):
            why = out.not_judged.get(cid) or _NOT_EXERCISED.get(cid, "not exercised")
            checks.append(CheckResult(cid, CheckStatus.SKIP, why))
        else:
            checks.append(CheckResult(cid, CheckStatus.PASS, CLAUSES[cid].title))
    for finding in out.findings:
        out.reproducers.setdefault(
            finding.clause,
            AgentReproducer(
                agent,
                envs[0][1] if len(envs) == 1 else _env_of(finding, envs),
                seed,
                finding.episode,
                finding.step,
                finding.clause,
            ),
        )
    return Report(
        f"{agent} (env: {env or 'bundled references'})",
        (),
        tuple(checks),
        strict=strict,
        meta={
            "latency_ms": out.latency,
            "action_budget_ms": budget_ms,
            "seconds": round(Clock.now() - started, 2),
        },
        reproducers=out.reproducers,
        groups=group_findings(out.findings),
    )


_NOT_EXERCISED = {
    "AG-1": "not exercised: no action mask was offered",
    "AG-5": "not exercised: the agent has no pending_work()",
    "AG-7": "not exercised: the agent does not declare deterministic = True",
    "AG-8": "not exercised: the agent has no state_dict()/load_state_dict()",
    "EXC-2": "not exercised: on_exception was never delivered",
}


def _env_of(finding: Finding, envs: list[tuple[str, str]]) -> str:
    for name, target in envs:
        if finding.message.startswith(f"[{name}]"):
            return target
    return envs[0][1]
