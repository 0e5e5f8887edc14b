"""The event-driven trainer: orchestration only, no learning.

One loop emits the grammar's events in order through one dispatcher (guards check a record
before it is emitted; then the event-order validator, agents and callbacks receive it), builds a
typed, frozen transition per step, and closes every scope it opened, whatever fails. See
``docs/event-model.md`` and section 3.4 of the spec for the failure table.
"""

from __future__ import annotations

import inspect
import numbers
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from marlspec.checks.exceptions import exception_findings
from marlspec.checks.findings import Finding, FindingLog, Mode
from marlspec.checks.transitions import joint_action_findings, outcome_findings
from marlspec.checks.validators import default_validators
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.events import Phase, Scope, Source
from marlspec.contracts.frozen import ReadOnlyDict, freeze
from marlspec.contracts.records import (
    AgentId,
    EndReason,
    EpisodeEnd,
    EpisodeStart,
    EventRecord,
    ExceptionInfo,
    Flush,
    ResetData,
    RunStatus,
    StepData,
    StepStart,
    TrainEnd,
    TrainStart,
)
from marlspec.envs import EnvAdapter, IntegrityProbe, adapt
from marlspec.errors import ContractViolation, LoadError, StepTimeout

from .agent import ActionRequest, agent_view
from .control import RunControl
from .dispatcher import Dispatcher, ListenerFailed
from .summary import RunSummary
from .timeout import CallGuard

__all__ = ["Trainer"]


class _Failure(Exception):
    """An exception with the place it arose (internal)."""

    def __init__(self, phase: Phase, source: Source, error: BaseException) -> None:
        self.phase = phase
        self.source = source
        self.error = error
        super().__init__(repr(error))


@dataclass(slots=True)
class _Episode:
    steps: int = 0
    failure: _Failure | None = None
    failure_step: int | None = None
    reported: bool = False
    close_failure: _Failure | None = None
    returns: dict[AgentId, float] = field(default_factory=dict)


@dataclass(slots=True)
class _Run:
    status: RunStatus = RunStatus.COMPLETED
    primary: BaseException | None = None
    begun: int = 0
    steps: int = 0
    returns: list[Mapping[AgentId, float]] = field(default_factory=list)
    reported: list[ExceptionInfo] = field(default_factory=list)
    unreported: list[BaseException] = field(default_factory=list)


_PLAIN_ACTIONS = frozenset({int, np.int64, np.int32, float, np.float32, np.float64, bool})


def _is_factory(env: Any) -> bool:
    if inspect.isclass(env):
        return True
    return callable(env) and not (hasattr(env, "step") and hasattr(env, "reset"))


class _CurrentEnv:
    """Forwards space queries to whatever env the trainer holds now (it may be rebuilt)."""

    __slots__ = ("_trainer",)

    def __init__(self, trainer: Trainer) -> None:
        self._trainer = trainer

    def observation_space(self, agent: str) -> Any:
        return self._trainer._adapter.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self._trainer._adapter.action_space(agent)

    @property
    def spec(self) -> EnvSpec:
        """The spec of the env instance the trainer holds now."""
        return self._trainer._adapter.spec


class Trainer:
    """Runs agents against an env and emits the spec's event stream.

    Args:
        env: a PettingZoo ``ParallelEnv`` or ``AECEnv``, a ``gymnasium.Env``, or a zero-argument
            factory (or class) returning one. With a factory the trainer can rebuild the env
            after a step timeout.
        agents: one agent object for every agent id, or a mapping from each id in
            ``possible_agents`` to its agent (one object may appear for several ids; agents may
            be of different kinds).
        callbacks: observers of the event stream, called after validators and agents.
        validation: ``"strict"`` (a MUST finding raises ``ContractViolation``), ``"collect"``
            (findings are recorded in the summary) or ``None`` (no validators; the trainer
            still refuses to build an incomplete transition).
        step_timeout: bound in seconds for each ``reset``/``step`` call, or ``None``.
        max_steps: end an episode after this many steps (reason ``step_limit``), or ``None``.
        recoverable: exception types after which the run goes on with the next episode.

    Raises:
        TypeError, ValueError: for arguments of the wrong kind, with what was expected.
        LoadError: when the env factory raises or returns something that is not an env.
    """

    def __init__(
        self,
        env: Any,
        agents: Any,
        callbacks: Sequence[object] = (),
        *,
        validation: Mode | str | None = Mode.STRICT,
        step_timeout: float | None = None,
        max_steps: int | None = None,
        recoverable: tuple[type[BaseException], ...] = (StepTimeout,),
    ) -> None:
        if max_steps is not None and (not isinstance(max_steps, int) or max_steps < 1):
            raise ValueError(f"max_steps must be a positive int or None, got {max_steps!r}")
        self._mode = None if validation is None else Mode(validation)
        self.findings = FindingLog(self._mode or Mode.COLLECT)
        self._guard = CallGuard(step_timeout)
        self._step_timeout = step_timeout
        self._factory: Callable[[], Any] | None = env if _is_factory(env) else None
        self._owns_env = self._factory is not None
        self._adapter: EnvAdapter = self._adapt(self._build() if self._factory else env)
        self.env_spec: EnvSpec = self._adapter.spec
        self._agent_spec = agent_view(self.env_spec)  # agents get copies of the env's spaces
        self._possible = frozenset(self.env_spec.possible_agents)
        self._groups, self._owner = _group_agents(agents, self.env_spec.possible_agents)
        self._callbacks = tuple(callbacks)
        self._max_steps = max_steps
        self._recoverable = tuple(recoverable)
        self.control = RunControl()
        self.last_summary: RunSummary | None = None
        self._parts: dict[
            tuple[AgentId, ...], tuple[ReadOnlyDict[AgentId, Any], frozenset[AgentId]]
        ] = {}
        listeners, guards = (
            default_validators(self.findings, self.env_spec, _CurrentEnv(self))
            if self._mode is not None
            else ([], [])
        )
        self._dispatcher = Dispatcher(
            [
                (Source.VALIDATOR, listeners),
                (Source.AGENT, [agent for agent, _ in self._groups]),
                (Source.CALLBACK, self._callbacks),
            ],
            guards,
        )
        self._unreported: list[BaseException] = []
        self._running = threading.Lock()

    # -- env ownership -------------------------------------------------------------------

    @property
    def env(self) -> Any:
        """The env as the user gave it (or as the factory built it)."""
        return self._adapter.raw

    def _build(self) -> Any:
        factory = self._factory
        if factory is None:  # pragma: no cover - guarded by callers
            raise LoadError("no env factory")
        try:
            return self._guard.call("build", factory)
        except StepTimeout:
            raise
        except Exception as err:
            raise LoadError(f"the env factory {factory!r} raised {err!r}") from err

    def _adapt(self, env: Any) -> EnvAdapter:
        validating = self._mode is not None
        probe = IntegrityProbe(self.findings) if validating else None
        return adapt(env, self.findings, probe, checks=validating)

    def _rebuild(self) -> None:
        """Abandon the env that hung and build a new one from the factory."""
        stale = self._adapter
        threading.Thread(target=_close_quietly, args=(stale,), daemon=True).start()
        self._guard = CallGuard(self._step_timeout)
        self._adapter = self._adapt(self._build())

    def close(self) -> None:
        """Close the env if the trainer built it, and stop the env-call worker."""
        if self._owns_env:
            _close_quietly(self._adapter)
        self._guard.close()

    def __enter__(self) -> Trainer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- events --------------------------------------------------------------------------

    def _emit(self, record: EventRecord, phase: Phase) -> None:
        """Deliver ``record`` to every listener; raise the first listener failure after."""
        try:
            self._dispatcher.dispatch(record)
        except ListenerFailed as err:
            self._unreported.extend(error for _, error in err.others)
            raise _Failure(phase, err.source, err.error) from err.error

    def _check(self, record: EventRecord) -> None:
        """Run the guards (strict validators) on ``record`` before it is emitted."""
        try:
            self._dispatcher.check(record)
        except ListenerFailed as err:
            raise _Failure(Phase.VALIDATION, Source.VALIDATOR, err.error) from err.error

    def _report(
        self,
        failure: _Failure,
        scope: Scope,
        episode: int | None,
        step: int | None,
        *,
        recoverable: bool,
        run: _Run,
    ) -> None:
        info = ExceptionInfo(
            scope=scope,
            episode=episode if scope is not Scope.RUN else None,
            step=step if scope is Scope.STEP else None,
            phase=failure.phase,
            source=failure.source,
            error=failure.error,
            recoverable=recoverable,
            origin_episode=episode,
            origin_step=step,
        )
        run.reported.append(info)
        try:
            self._dispatcher.dispatch(info)
        except ListenerFailed as err:
            run.unreported.append(err.error)
            run.unreported.extend(error for _, error in err.others)

    def _is_recoverable(self, failure: _Failure) -> bool:
        return isinstance(failure.error, self._recoverable) and isinstance(failure.error, Exception)

    # -- the run -------------------------------------------------------------------------

    def request_stop(self, reason: str = "requested") -> None:
        """End the run at the next step boundary (same as ``control.request_stop``)."""
        self.control.request_stop(reason)

    def run(
        self,
        episodes: int = 1,
        seed: int | None = None,
        *,
        options: Mapping[str, Any] | None = None,
        raise_on_failure: bool = True,
    ) -> RunSummary:
        """Run ``episodes`` episodes; episode ``i`` resets with ``seed + i``.

        Every scope that opens is closed; ``on_train_end`` always follows ``on_train_start``.

        Returns:
            The run's summary (also kept as ``last_summary``).

        Raises:
            The exception that ended the run, after all scopes are closed, unless
            ``raise_on_failure`` is false; a ``KeyboardInterrupt`` (Ctrl-C) is raised even then,
            since it is the user's stop, not a failure to report. A recoverable exception (a
            step timeout) does not end the run; when the env cannot be rebuilt the run ends with
            status ``timed_out``.
            RuntimeError: the trainer is already running (``run`` called from a listener or
                from another thread); the running run goes on, nothing is emitted.
        """
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 0:
            raise ValueError(f"episodes must be a non-negative int, got {episodes!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise TypeError(f"seed must be an int or None, got {type(seed).__name__}")
        if not self._running.acquire(blocking=False):
            raise RuntimeError(
                "Trainer.run() was called while this trainer is already running (from one of "
                "its own agents, callbacks or hooks, or from another thread); one trainer runs "
                "one run at a time: use a second Trainer, or call run() again after it returns"
            )
        try:
            summary, primary = self._run(episodes, seed, options)
        finally:
            self._running.release()
        interrupt = next(
            (
                e
                for e in (primary, *(i.error for i in summary.exceptions), *summary.unreported)
                if isinstance(e, KeyboardInterrupt)
            ),
            None,
        )
        if interrupt is not None:
            raise interrupt
        if primary is not None and raise_on_failure:
            raise primary
        return summary

    def _run(
        self, episodes: int, seed: int | None, options: Mapping[str, Any] | None
    ) -> tuple[RunSummary, BaseException | None]:
        self.control = RunControl()
        self.findings.clear()
        self.findings.at(None, None)
        run = _Run()
        self._unreported = run.unreported
        try:
            start = TrainStart(episodes, seed, self._agent_spec, self.control)
            self._emit(start, Phase.TRAIN_START)
        except _Failure as failure:
            self._fail(run, failure, None, None)
        else:
            for index in range(episodes):
                if self.control.stop_requested:  # asked for in on_train_start
                    run.status = RunStatus.STOPPED
                    break
                run.begun += 1
                ep_seed = None if seed is None else seed + index
                ep = self._episode(index, ep_seed, options, run)
                run.steps += ep.steps
                run.returns.append(ReadOnlyDict(ep.returns))
                if not self._go_on(run, index, ep):
                    break
        self.findings.at(None, None)
        try:
            self._emit(TrainEnd(run.status, run.begun, run.steps), Phase.TRAIN_END)
        except _Failure as failure:
            run.unreported.append(failure.error)
            if run.primary is None:
                run.status, run.primary = RunStatus.FAILED, failure.error
        summary = RunSummary(
            status=run.status,
            episodes=run.begun,
            steps=run.steps,
            returns=tuple(run.returns),
            findings=(
                *self.findings.findings,
                *exception_findings(run.reported, known=self.findings.findings),
            ),
            exceptions=tuple(run.reported),
            unreported=tuple(run.unreported),
            stop_reason=self.control.reason,
        )
        self.last_summary = summary
        return summary, run.primary

    def _fail(self, run: _Run, failure: _Failure, episode: int | None, step: int | None) -> None:
        """Report ``failure`` at run level and mark the run failed."""
        self._report(failure, Scope.RUN, episode, step, recoverable=False, run=run)
        run.status, run.primary = RunStatus.FAILED, failure.error

    def _go_on(self, run: _Run, index: int, ep: _Episode) -> bool:
        """After an episode: report what is left to report, decide whether the run goes on."""
        if ep.failure is not None and not ep.reported:
            self._fail(run, ep.failure, index, ep.failure_step)
            if ep.close_failure is not None:
                run.unreported.append(ep.close_failure.error)
            return False
        if ep.close_failure is not None:
            self._fail(run, ep.close_failure, index, None)
            return False
        if ep.failure is not None:
            if not self._is_recoverable(ep.failure):
                run.status, run.primary = RunStatus.FAILED, ep.failure.error
                return False
            if isinstance(ep.failure.error, StepTimeout):
                if self._factory is None:
                    run.status = RunStatus.TIMED_OUT
                    return False
                try:
                    self._rebuild()
                except Exception as err:
                    self._fail(run, _Failure(Phase.ENV_BUILD, Source.ENV, err), None, None)
                    return False
        if self.control.stop_requested:
            run.status = RunStatus.STOPPED
            return False
        return True

    def _episode(
        self,
        index: int,
        seed: int | None,
        options: Mapping[str, Any] | None,
        run: _Run,
    ) -> _Episode:
        ep = _Episode()
        reason = EndReason.DONE
        self.findings.at(index, None)
        try:
            self._emit(EpisodeStart(index, seed), Phase.EPISODE_START)
            reset = self._env_call(Phase.ENV_RESET, "reset", self._adapter.reset, seed, options)
            data = ResetData(
                index,
                reset.agents,
                reset.active,
                reset.observations,
                reset.infos,
                reset.state,
                reset.extras,
            )
            self._check(data)
        except _Failure as failure:
            self._report(
                failure,
                Scope.EPISODE,
                index,
                None,
                recoverable=self._is_recoverable(failure),
                run=run,
            )
            ep.failure, ep.reported, reason = failure, True, EndReason.FAILED
        else:
            try:
                self._emit(data, Phase.RESET)
            except _Failure as failure:
                ep.failure, reason = failure, EndReason.FAILED
            else:
                reason = self._steps(index, data, ep, run)
        for record, phase in (
            (EpisodeEnd(index, ep.steps, reason, ReadOnlyDict(ep.returns)), Phase.EPISODE_END),
            (Flush(index), Phase.FLUSH),
        ):
            try:
                self._emit(record, phase)
            except _Failure as failure:
                if ep.close_failure is None:
                    ep.close_failure = failure
                else:
                    run.unreported.append(failure.error)
        return ep

    def _env_call(self, phase: Phase, name: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return self._guard.call(name, fn, *args)
        except BaseException as err:
            raise _Failure(phase, Source.ENV, err) from err

    def _steps(
        self,
        index: int,
        reset: ResetData,
        ep: _Episode,
        run: _Run,
    ) -> EndReason:
        active = reset.active
        observations: Mapping[AgentId, Any] = reset.observations
        infos: Mapping[AgentId, Any] = reset.infos
        state = reset.state
        returns = ep.returns
        possible = self._possible
        dispatcher = self._dispatcher
        findings = self.findings
        step = 0
        while active:
            if self.control.stop_requested:  # asked for in on_episode_start or on_reset
                return EndReason.STOPPED
            if self._max_steps is not None and step >= self._max_steps:
                return EndReason.STEP_LIMIT
            findings.episode, findings.step = index, step
            # adapters guarantee every active agent an observation and an info (API-3), so
            # equal sizes mean equal key sets: reuse the frozen mapping instead of copying it
            obs_now = (
                observations
                if len(observations) == len(active)
                else ReadOnlyDict({a: observations[a] for a in active})
            )
            infos_now = (
                infos if len(infos) == len(active) else ReadOnlyDict({a: infos[a] for a in active})
            )
            try:
                if dispatcher.listens(StepStart.event):
                    self._emit(
                        StepStart(index, step, active, obs_now, infos_now), Phase.BEFORE_STEP
                    )
                actions, sent = self._actions(index, step, active, obs_now, infos_now)
                outcome = self._env_call(Phase.ENV_STEP, "step", self._adapter.step, sent)
                missing = outcome_findings(
                    active,
                    outcome.rewards,
                    outcome.terminations,
                    outcome.truncations,
                    outcome.infos,
                    outcome.observations,
                )
                if missing:
                    raise _Failure(Phase.ENV_STEP, Source.ENV, ContractViolation(missing))
                data = StepData(
                    index,
                    step,
                    active,
                    obs_now,
                    actions,
                    outcome.rewards,
                    outcome.terminations,
                    outcome.truncations,
                    outcome.infos,
                    outcome.observations,
                    outcome.agents,
                    state,
                    outcome.state,
                    outcome.extras,
                )
                self._check(data)
            except _Failure as failure:
                self._report(
                    failure,
                    Scope.STEP,
                    index,
                    step,
                    recoverable=self._is_recoverable(failure),
                    run=run,
                )
                ep.failure, ep.failure_step, ep.reported = failure, step, True
                return EndReason.FAILED
            for agent, reward in outcome.rewards.items():
                if agent in possible and (
                    type(reward) is float or isinstance(reward, numbers.Real)
                ):
                    returns[agent] = returns.get(agent, 0.0) + float(reward)
            try:
                self._emit(data, Phase.AFTER_STEP)
            except _Failure as failure:  # every listener has the step: it is complete
                ep.failure, ep.failure_step, ep.steps = failure, step, step + 1
                return EndReason.FAILED
            step += 1
            ep.steps = step
            active, observations, infos, state = (
                outcome.active,
                outcome.observations,
                outcome.infos,
                outcome.state,
            )
        return EndReason.DONE

    def _actions(
        self,
        index: int,
        step: int,
        active: tuple[AgentId, ...],
        observations: Mapping[AgentId, Any],
        infos: Mapping[AgentId, Any],
    ) -> tuple[ReadOnlyDict[AgentId, Any], dict[AgentId, Any]]:
        """Ask each agent object for its ids' actions: (frozen joint action, dict for the env)."""
        sent: dict[AgentId, Any] = {}
        if len(self._groups) == 1:
            plan: Iterable[tuple[Any, tuple[AgentId, ...]]] = ((self._groups[0][0], active),)
        else:
            owned: dict[int, tuple[Any, list[AgentId]]] = {}
            for agent_id in active:
                owner = self._owner[agent_id]
                owned.setdefault(id(owner), (owner, []))[1].append(agent_id)
            plan = [(owner, tuple(ids)) for owner, ids in owned.values()]
        for owner, ids in plan:
            spaces, wanted = self._request_parts(ids)
            request = ActionRequest(
                index,
                step,
                ids,
                observations
                if len(ids) == len(active)
                else ReadOnlyDict({a: observations[a] for a in ids}),
                infos if len(ids) == len(active) else ReadOnlyDict({a: infos[a] for a in ids}),
                spaces,
            )
            try:
                answer = owner.get_action(request)
            except BaseException as err:
                raise _Failure(Phase.GET_ACTION, Source.AGENT, err) from err
            if type(answer) is dict and answer.keys() == wanted:
                sent.update(answer)
                continue
            if not isinstance(answer, Mapping):
                raise _Failure(
                    Phase.GET_ACTION,
                    Source.AGENT,
                    ContractViolation(
                        [
                            Finding(
                                "TC-1",
                                f"get_action of {type(owner).__name__} must return a mapping "
                                f"from agent id to action, got {type(answer).__name__}",
                            )
                        ]
                    ),
                )
            wrong = joint_action_findings(ids, answer)
            if wrong:
                raise _Failure(Phase.GET_ACTION, Source.AGENT, ContractViolation(wrong))
            sent.update(answer)
        try:
            if set(map(type, sent.values())) <= _PLAIN_ACTIONS:  # ints: nothing to copy
                frozen = ReadOnlyDict(sent)
            else:
                frozen = ReadOnlyDict({a: freeze(v) for a, v in sent.items()})
        except BaseException as err:  # an action that cannot even be copied
            raise _Failure(Phase.GET_ACTION, Source.AGENT, err) from err
        return frozen, sent

    def _request_parts(
        self, ids: tuple[AgentId, ...]
    ) -> tuple[ReadOnlyDict[AgentId, Any], frozenset[AgentId]]:
        """The action spaces and the id set of an ActionRequest for ``ids`` (cached)."""
        parts = self._parts.get(ids)
        if parts is None:
            spaces = self._agent_spec.action_spaces
            parts = (ReadOnlyDict({a: spaces[a] for a in ids}), frozenset(ids))
            self._parts[ids] = parts
        return parts


def _close_quietly(adapter: EnvAdapter) -> None:
    try:
        adapter.close()
    except Exception:  # closing an env that already failed: nothing more to report
        return


def _group_agents(
    agents: Any, possible: tuple[AgentId, ...]
) -> tuple[list[tuple[Any, tuple[AgentId, ...]]], dict[AgentId, Any]]:
    """Resolve ``agents`` into (agent object, its ids) groups in possible-agent order."""
    if isinstance(agents, Mapping):
        missing = [a for a in possible if a not in agents]
        extra = [a for a in agents if a not in possible]
        if missing or extra:
            raise ValueError(
                "the agents mapping must have one entry per possible agent; "
                + (f"missing {missing!r} " if missing else "")
                + (f"unknown {extra!r}" if extra else "")
            )
        owner = {a: agents[a] for a in possible}
    else:
        owner = dict.fromkeys(possible, agents)
    groups: dict[int, tuple[Any, list[AgentId]]] = {}
    for agent_id, obj in owner.items():
        if not callable(getattr(obj, "get_action", None)):
            raise TypeError(
                f"the agent for {agent_id!r} ({type(obj).__name__}) has no get_action(request) "
                "method; see marlspec.Agent"
            )
        groups.setdefault(id(obj), (obj, []))[1].append(agent_id)
    return [(obj, tuple(ids)) for obj, ids in groups.values()], owner
