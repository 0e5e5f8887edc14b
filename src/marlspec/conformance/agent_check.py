"""check_agent: certify an agent (the library behind ``marlspec check-agent``).

The agent factory receives the env's :class:`~marlspec.contracts.EnvSpec` and returns an agent.
The whole session runs in a child interpreter (:mod:`.child`): the agent meets the same trainer
and validators as in training, on the given env or on each bundled reference env, while the
child reports every agent call before making it. The parent waits at most ``timeout`` seconds
for each report, so an agent that hangs is a TO-2 finding and one that crashes the process an
EXC-2 finding; the checker never hangs.
"""

from __future__ import annotations

import copy
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding
from marlspec.checks.spaces import describe_mismatch
from marlspec.contracts.events import Event, Source
from marlspec.contracts.frozen import freeze
from marlspec.contracts.records import StepData
from marlspec.envs.base import AdapterBase
from marlspec.errors import LoadError
from marlspec.spec.clauses import CLAUSES
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback, hook_of

from .actions import action_mask
from .child import Child, ChildDied, ChildTimeout, attach, describe_exit
from .report import CheckResult, CheckStatus, Report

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

_REFERENCES = "marlspec.envs.references"
_GRACE_S = 2.0
_LOAD_S = 60.0
"""Bound for starting the child, importing the targets and calling the agent factory."""
_MAX_PER_CLAUSE = 100
"""Findings the probe keeps per clause and env (like ``FindingLog``)."""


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


# -- the child: one agent against one env ----------------------------------------------------


def _is_refused_write(err: BaseException) -> bool:
    text = str(err)
    return (isinstance(err, ValueError) and "read-only" in text) or (
        isinstance(err, TypeError) and "read-only" in text
    )


def _child_processes() -> set[int]:
    """Pids of the live children of this process (Linux /proc; empty elsewhere)."""
    import os

    mine, found = os.getpid(), set()
    for entry in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = entry.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if len(fields) > 2 and fields[1] == str(mine) and fields[0] != "Z":
            found.add(int(entry.parent.name))
    return found


class _Probe(Callback):
    """Wraps the agent: reports each call to the parent, times it, checks masks and flushes."""

    def __init__(self, agent: Any, notify: Callable[[tuple[Any, ...]], None], env: str) -> None:
        self.agent = agent
        self.notify = notify
        self.env = env
        self.findings: list[Finding] = []
        self.act_s: list[float] = []
        self.hook_s: list[float] = []
        self._since_act = 0.0
        self.requests: list[ActionRequest] = []
        self.actions: list[tuple[int, int, dict[str, Any]]] = []
        self.masks_seen = False
        self.flushes_checked = 0
        self.exceptions_seen = 0
        self.raised: list[tuple[str, int | None, int | None, BaseException]] = []
        """What the agent raised: (call, episode, step, exception), reported or not."""
        self._hooks = {e: hook_of(agent, e) for e in Event}

    def _finding(
        self,
        clause: str,
        message: str,
        episode: int | None = None,
        step: int | None = None,
        agent: str | None = None,
    ) -> None:
        if sum(f.clause == clause for f in self.findings) < _MAX_PER_CLAUSE:
            self.findings.append(Finding(clause, f"[{self.env}] {message}", episode, step, agent))

    def get_action(self, request: ActionRequest) -> Any:
        self.notify(("call", "get_action", request.episode, request.step))
        if self._since_act:
            self.hook_s.append(self._since_act)
            self._since_act = 0.0
        start = time.perf_counter()
        try:
            answer = self.agent.get_action(request)
        except BaseException as err:
            self.raised.append(("get_action", request.episode, request.step, err))
            raise
        finally:
            self.act_s.append(time.perf_counter() - start)
            self.notify(("done",))
        if request.episode >= 1 or len(self.requests) < 256:
            self.requests.append(request)
        if isinstance(answer, Mapping):
            self.actions.append((request.episode, request.step, dict(answer)))
            for agent_id in request.agents:
                space = request.action_spaces[agent_id]
                if agent_id not in answer or not self._in_space(request, agent_id, answer):
                    continue
                mask = action_mask(request.observations[agent_id], request.infos.get(agent_id, {}))
                if mask is None or not hasattr(space, "n"):
                    continue
                self.masks_seen = True
                try:
                    index = int(answer[agent_id]) - int(getattr(space, "start", 0))
                    allowed = 0 <= index < len(mask) and bool(mask[index])
                except (TypeError, ValueError):
                    continue  # not an index
                if not allowed:
                    self._finding(
                        "AG-1",
                        f"chose {answer[agent_id]!r} for {agent_id!r}, which "
                        "its action_mask forbids",
                        request.episode,
                        request.step,
                        str(agent_id),
                    )
        return answer

    def _in_space(self, request: ActionRequest, agent_id: Any, answer: Mapping[Any, Any]) -> bool:
        """SP-4, checked here, before the env sees the action (an env may raise on it)."""
        space = request.action_spaces[agent_id]
        try:
            action = freeze(answer[agent_id])
        except Exception:
            return False  # cannot be frozen: the trainer reports it (EXC-2)
        try:
            inside = bool(space.contains(action))
        except Exception:
            inside = False
        if not inside:
            self._finding(
                "SP-4",
                f"the agent's action for {agent_id!r} is {describe_mismatch(space, action)}",
                request.episode,
                request.step,
                str(agent_id),
            )
        return inside

    def _call(self, event: Event, data: Any) -> None:
        hook = self._hooks[event]
        if hook is None:
            return
        self.notify(("call", event.value, data.episode, data.step))
        start = time.perf_counter()
        try:
            hook(data)  # type: ignore[operator]
        except BaseException as err:
            self.raised.append((event.value, data.episode, data.step, err))
            raise
        finally:
            spent = time.perf_counter() - start
            self.notify(("done",))
            if event in (Event.BEFORE_STEP, Event.AFTER_STEP):
                self._since_act += spent

    def on_train_start(self, data: Any) -> None:
        self._call(Event.TRAIN_START, data)

    def on_episode_start(self, data: Any) -> None:
        self._call(Event.EPISODE_START, data)

    def on_reset(self, data: Any) -> None:
        self._call(Event.RESET, data)

    def before_step(self, data: Any) -> None:
        self._call(Event.BEFORE_STEP, data)

    def after_step(self, data: StepData) -> None:
        self._call(Event.AFTER_STEP, data)

    def on_episode_end(self, data: Any) -> None:
        self._call(Event.EPISODE_END, data)

    def on_flush(self, data: Any) -> None:
        self._call(Event.FLUSH, data)
        pending = getattr(self.agent, "pending_work", None)
        if callable(pending):
            self.flushes_checked += 1
            left = pending()
            if left:
                self._finding(
                    "AG-5",
                    f"pending_work() is {left!r} right after on_flush returned; "
                    "wait for queued updates in on_flush",
                    data.episode,
                )

    def on_train_end(self, data: Any) -> None:
        self._call(Event.TRAIN_END, data)

    def on_exception(self, data: Any) -> None:
        self.exceptions_seen += 1
        self._call(Event.EXCEPTION, data)


class ScheduledFault(RuntimeError):
    """The fault the agent check injects to exercise ``on_exception`` (recoverable)."""


class _Faulty(AdapterBase):
    """An adapter that raises :class:`ScheduledFault` once, at step 2 of episode 1."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self._episode = -1
        self._step = 0
        self._fired = False

    @property
    def spec(self) -> Any:
        return self._inner.spec

    @property
    def raw(self) -> Any:
        return self._inner.raw

    def observation_space(self, agent: str) -> Any:
        return self._inner.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self._inner.action_space(agent)

    def bind_log(self, log: Any) -> None:
        self._inner.bind_log(log)

    def reset(self, seed: int | None, options: Any) -> Any:
        self._episode += 1
        self._step = 0
        return self._inner.reset(seed, options)

    def step(self, actions: Any) -> Any:
        self._step += 1
        if self._episode == 1 and self._step == 3 and not self._fired:
            self._fired = True
            raise ScheduledFault("fault injected by marlspec check-agent to exercise on_exception")
        return self._inner.step(actions)

    def close(self) -> None:
        self._inner.close()


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def _one_env(
    agent_target: str,
    env_target: str,
    env_name: str,
    seed: int,
    episodes: int,
    budget_s: float,
    notify: Callable[[tuple[Any, ...]], None],
) -> dict[str, Any]:
    """Run the agent on one env in this (child) process; return what was found."""
    from marlspec.checks.findings import FindingLog, Mode
    from marlspec.envs import adapt
    from marlspec.trainer.trainer import Trainer

    from .targets import env_factory, load_target

    factory = load_target(agent_target)
    make_env = env_factory(env_target)
    if not callable(factory):
        raise LoadError(
            f"{agent_target}: {type(factory).__name__} is not callable (expected an "
            "agent factory taking the env's EnvSpec)"
        )

    def build() -> Any:
        return _Faulty(adapt(make_env(), FindingLog(Mode.COLLECT)))

    spec = build().spec

    def fresh_agent() -> Any:
        notify(("call", "the agent factory", None, None))
        try:
            agent = factory(spec)
        except Exception as err:
            raise LoadError(
                f"{agent_target}: the agent factory raised {type(err).__name__}: {err}"
            ) from err
        notify(("done",))
        if not callable(getattr(agent, "get_action", None)):
            raise LoadError(
                f"{agent_target}: the factory returned {type(agent).__name__}, "
                "which has no get_action(request) method"
            )
        return agent

    threads_before = set(threading.enumerate())
    children_before = _child_processes()
    agent = fresh_agent()
    probe = _Probe(agent, notify, env_name)
    trainer = Trainer(
        build, probe, validation="collect", max_steps=200, recoverable=(ScheduledFault,)
    )
    notify(("phase", "run"))
    summary = trainer.run(episodes=episodes, seed=seed, raise_on_failure=False)
    trainer.close()
    findings = list(probe.findings) + _raised_findings(probe, summary, env_name)
    for f in summary.findings:
        if f.clause == "TC-1":  # SP-4: the probe checked every action before the env saw it
            findings.append(
                Finding(f.clause, f"[{env_name}] {f.message}", f.episode, f.step, f.agent)
            )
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
    notify(("phase", "leftovers"))
    findings += _leftovers(threads_before, children_before, env_name)
    exercised = {
        "AG-1": probe.masks_seen,
        "AG-5": probe.flushes_checked > 0,
        "EXC-2": probe.exceptions_seen > 0,
    }
    exercised["AG-7"] = bool(getattr(agent, "deterministic", False))
    if exercised["AG-7"]:
        notify(("phase", "determinism"))
        findings += _determinism(probe, fresh_agent(), build, seed, episodes, env_name, notify)
    has_state = callable(getattr(agent, "state_dict", None)) and callable(
        getattr(agent, "load_state_dict", None)
    )
    exercised["AG-8"] = has_state and bool(probe.requests)
    if exercised["AG-8"]:
        notify(("phase", "reload"))
        findings += _reload(agent, fresh_agent(), probe.requests, env_name, notify)
    return {
        "findings": findings,
        "exercised": exercised,
        "latency_ms": {
            "get_action_p50": round(p50 * 1e3, 3),
            "get_action_p99": round(p99 * 1e3, 3),
            "hooks_p50": round(h50 * 1e3, 3),
            "hooks_p99": round(h99 * 1e3, 3),
            "actions": len(probe.act_s),
        },
        "steps": summary.steps,
    }


def _raised_findings(probe: _Probe, summary: Any, env_name: str) -> list[Finding]:
    """EXC-2 (or AG-2, for a refused write) for each exception the agent raised.

    Reported exceptions become findings through ``exception_findings`` (an unfreezable action
    included); the probe's own record adds those the trainer could not report (raised in
    ``on_exception`` or ``on_train_end``, or a second failure in one scope).
    """
    from marlspec.checks.exceptions import exception_findings

    found: list[Finding] = []
    reported = set()
    for info in summary.exceptions:
        if info.source != Source.AGENT:
            continue
        reported.add(id(info.error))
        for f in exception_findings([info]):
            if f.clause != "EXC-2":
                continue  # a ContractViolation (TC-1) stands for its own clause
            if _is_refused_write(info.error):
                message = f"the agent tried to modify an input it was given: {f.message}"
                found.append(Finding("AG-2", f"[{env_name}] {message}", f.episode, f.step))
            else:
                found.append(Finding("EXC-2", f"[{env_name}] {f.message}", f.episode, f.step))
    for call, episode, step, error in probe.raised:
        if id(error) in reported or not isinstance(error, Exception):
            continue  # reported above, or an interrupt (no clause)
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


def _leftovers(
    threads_before: set[threading.Thread], children_before: set[int], env_name: str
) -> list[Finding]:
    """AG-6: threads and child processes still running after a grace period."""
    deadline = time.monotonic() + _GRACE_S
    while True:
        threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        children = _child_processes() - children_before
        if not (threads or children) or time.monotonic() > deadline:
            break
        time.sleep(0.05)  # bounded grace period for the agent's own shutdown (not test sync)
    if not (threads or children):
        return []
    names = ", ".join(t.name for t in threads) + (
        f"; child pids {sorted(children)}" if children else ""
    )
    return [
        Finding("AG-6", f"[{env_name}] still running {_GRACE_S:g} s after on_train_end: {names}")
    ]


def _determinism(
    probe: _Probe,
    fresh: Any,
    build: Callable[[], Any],
    seed: int,
    episodes: int,
    env_name: str,
    notify: Callable[[tuple[Any, ...]], None],
) -> list[Finding]:
    """AG-7: a fresh agent, same env and seed, same actions."""
    from marlspec.trainer.trainer import Trainer

    again = _Probe(fresh, notify, env_name)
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


def _reload(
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


def _child_main(argv: list[str]) -> None:
    conn, rest = attach(argv)
    agent_target, seed, episodes, budget_s = rest[0], int(rest[1]), int(rest[2]), float(rest[3])
    envs = [tuple(item.split("=", 1)) for item in rest[4:]]
    for name, target in envs:
        conn.send(("env", name))
        try:
            result = _one_env(agent_target, target, name, seed, episodes, budget_s, conn.send)
        except LoadError as err:
            conn.send(("load-error", str(err)))
            return
        except BaseException as err:
            conn.send(("error", name, f"{type(err).__name__}: {err}"))
            continue
        conn.send(("result", name, result))
    conn.send(("finished",))


# -- the parent ------------------------------------------------------------------------------


@dataclass(slots=True)
class _Outcome:
    findings: list[Finding] = field(default_factory=list)
    exercised: dict[str, bool] = field(default_factory=dict)
    latency: dict[str, Any] = field(default_factory=dict)
    reproducers: dict[str, AgentReproducer] = field(default_factory=dict)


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
            "marlspec.conformance.agent_check",
            [
                agent,
                str(seed),
                str(episodes),
                repr(budget_s),
                *(f"{n}={t}" for n, t in remaining),
            ],
            prefix="marlspec-agent-",
        )
        child.start()
        current: str | None = None
        last: tuple[Any, ...] = ()
        last_call: tuple[Any, ...] = ()
        bound = loading  # the interpreter starts, imports the targets, builds the env
        try:
            while True:
                message = child.receive(bound)
                kind = message[0]
                if kind == "env":
                    current, last, last_call, bound = message[1], (), (), loading
                elif kind == "call":
                    last = last_call = message
                    bound = loading if message[1] == "the agent factory" else timeout
                elif kind == "done":
                    last, bound = message, timeout
                elif kind == "phase":
                    last = message
                    bound = timeout + (_GRACE_S if message[1] == "leftovers" else 0.0)
                elif kind == "result":
                    result = message[2]
                    out.findings += result["findings"]
                    out.latency[message[1]] = result["latency_ms"]
                    for key, value in result["exercised"].items():
                        out.exercised[key] = out.exercised.get(key, False) or value
                    remaining.pop(0)
                    current, last, bound = None, (), loading
                elif kind == "error":
                    out.findings.append(
                        Finding(
                            "EXC-2", f"[{message[1]}] the check of the agent failed: {message[2]}"
                        )
                    )
                    remaining.pop(0)
                elif kind == "load-error":
                    raise LoadError(message[1])
                elif kind == "finished":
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
    else:
        clause = "EXC-2"
        tail = output.strip().splitlines()[-1:] or [""]
        text = (
            f"[{current}] the process died ({describe_exit(err.exitcode)}) during "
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
    from .targets import env_factory, load_target

    load_target(agent)
    if env is not None:
        env_factory(env)
    out = _Outcome()
    started = time.perf_counter()
    envs = _envs(env)
    _supervise(agent, envs, seed, max(2, episodes), action_budget_ms / 1e3, timeout, out)
    failed = {f.clause for f in out.findings}
    checks = []
    for cid in AGENT_CLAUSES:
        if cid in failed:
            checks.append(CheckResult(cid, CheckStatus.FAIL, CLAUSES[cid].title))
        elif not out.exercised.get(cid, cid not in _NOT_EXERCISED):
            checks.append(
                CheckResult(cid, CheckStatus.SKIP, _NOT_EXERCISED.get(cid, "not exercised"))
            )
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
        tuple(out.findings),
        tuple(checks),
        strict=strict,
        meta={
            "latency_ms": out.latency,
            "action_budget_ms": action_budget_ms,
            "seconds": round(time.perf_counter() - started, 2),
        },
        reproducers=out.reproducers,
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


if __name__ == "__main__":
    _child_main(sys.argv[1:])
