"""The event-driven trainer: orchestration only, no learning.

One loop emits the grammar's events in order through one dispatcher (guards check a record
before it is emitted; then the event-order validator, agents and callbacks receive it), builds a
typed, frozen transition per step, and closes every scope it opened, whatever fails. See
``docs/event-model.md`` and section 3.4 of the spec for the failure table.
"""

from __future__ import annotations

import functools
import inspect
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from marlspec.checks.exceptions import exception_findings
from marlspec.checks.findings import FindingLog, Mode
from marlspec.checks.transitions import outcome_findings
from marlspec.checks.validators import default_validators
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.events import Event, Phase, Scope, Source
from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.needs import Needs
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
    TrainEnd,
    TrainStart,
)
from marlspec.envs import EnvAdapter, IntegrityProbe, adapt, stepper
from marlspec.errors import ContractViolation, LoadError, StepTimeout

from .acting import ActionPath, freeze_actions, group_agents, restrict
from .agent import agent_view
from .capture import Capture
from .control import RunControl
from .current import CurrentEnv
from .dispatcher import Delivery, Dispatcher, ListenerFailed
from .failure import Failure
from .state import EpisodeState, RunState, add_returns
from .summary import RunSummary
from .timeout import CallGuard

__all__ = ["Trainer"]


def _is_factory(env: Any) -> bool:
    if inspect.isclass(env):
        return True
    return callable(env) and not (hasattr(env, "step") and hasattr(env, "reset"))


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
        self._current = CurrentEnv(self._adapter)  # what the validators ask for spaces
        self._agent_spec = agent_view(self.env_spec)  # agents get copies of the env's spaces
        self._possible = frozenset(self.env_spec.possible_agents)
        groups, owner = group_agents(agents, self.env_spec.possible_agents)
        acting = [agent for agent, _ in groups]  # each agent object once, in possible order
        self._callbacks = tuple(callbacks)
        self._max_steps = max_steps
        self._recoverable = tuple(recoverable)
        self.control = RunControl()
        self.last_summary: RunSummary | None = None
        listeners, guards = (
            default_validators(self.findings, self.env_spec, self._current)
            if self._mode is not None
            else ([], [])
        )
        self._dispatcher = Dispatcher(
            [
                (Source.VALIDATOR, listeners),
                (Source.AGENT, acting),
                (Source.CALLBACK, self._callbacks),
            ],
            guards,
        )
        # capture only what someone reads (see Needs); the adapter is told, records are masked
        self._capture = Capture(acting, [*listeners, *guards, *self._callbacks])
        self._adapter.capture(self._capture.needs)
        self._acting = ActionPath(groups, owner, self._agent_spec, self._capture.request)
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
        except (StepTimeout, LoadError):  # a LoadError says what failed already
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
        adapter = self._adapt(self._build())
        unlike = self.env_spec.unlike(adapter.spec)
        if unlike is not None:  # the agents were made for the first env's ids and spaces
            threading.Thread(target=_close_quietly, args=(adapter,), daemon=True).start()
            raise LoadError(f"the env factory built an env unlike the first one: {unlike}")
        self._adapter = adapter
        self._adapter.capture(self._capture.needs)
        self._current.bind(self._adapter)

    @property
    def needs(self) -> Needs:
        """The optional record parts this trainer captures: what its subscribers declared."""
        return self._capture.needs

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

    def _emit(self, record: EventRecord, phase: Phase, delivery: Delivery | None = None) -> None:
        """Deliver ``record`` to every listener (through ``delivery``, the dispatcher's resolved
        :meth:`~Dispatcher.delivery` for its event, when given); raise the first listener
        failure after."""
        if delivery is None:
            try:
                self._dispatcher.dispatch(record)
            except ListenerFailed as err:
                raise self._delivery_failure(err, phase) from err.error
            return
        call, failed = delivery
        try:
            call(record)
        except BaseException as err:
            lost = failed(err)
            raise self._delivery_failure(lost, phase) from lost.error

    def _delivery_failure(self, err: ListenerFailed, phase: Phase) -> Failure:
        """The failure to report for a delivery in which listeners raised (the first one; the
        others are kept as unreported)."""
        self._unreported.extend(error for _, error in err.others)
        return Failure(phase, err.source, err.error)

    def _check(self, record: EventRecord) -> None:
        """Run the guards (strict validators) on ``record`` before it is emitted."""
        try:
            self._dispatcher.check(record)
        except ListenerFailed as err:
            raise _rejected(err) from err.error

    def _report(
        self,
        failure: Failure,
        scope: Scope,
        episode: int | None,
        step: int | None,
        *,
        recoverable: bool,
        run: RunState,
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

    def _is_recoverable(self, failure: Failure) -> bool:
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
            self._guard.close()  # no env-call worker outlives a run (the next call starts one)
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
        run = RunState()
        self._unreported = run.unreported
        try:
            start = TrainStart(episodes, seed, self._agent_spec, self.control)
            self._emit(start, Phase.TRAIN_START)
        except Failure as failure:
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
        except Failure as failure:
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

    def _fail(self, run: RunState, failure: Failure, episode: int | None, step: int | None) -> None:
        """Report ``failure`` at run level and mark the run failed."""
        self._report(failure, Scope.RUN, episode, step, recoverable=False, run=run)
        run.status, run.primary = RunStatus.FAILED, failure.error

    def _go_on(self, run: RunState, index: int, ep: EpisodeState) -> bool:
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
                    self._fail(run, Failure(Phase.ENV_BUILD, Source.ENV, err), None, None)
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
        run: RunState,
    ) -> EpisodeState:
        ep = EpisodeState()
        reason = EndReason.DONE
        self.findings.at(index, None)
        try:
            self._emit(EpisodeStart(index, seed), Phase.EPISODE_START)
            reset = self._env_call(Phase.ENV_RESET, "reset", self._adapter.reset, seed, options)
            data = self._capture.reset_data(index, reset)
            self._check(data)
        except Failure as failure:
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
            except Failure as failure:
                ep.failure, reason = failure, EndReason.FAILED
            else:
                reason = self._steps(index, data, ep, run)
        for record, phase in (
            (EpisodeEnd(index, ep.steps, reason, ReadOnlyDict(ep.returns)), Phase.EPISODE_END),
            (Flush(index), Phase.FLUSH),
        ):
            try:
                self._emit(record, phase)
            except Failure as failure:
                if ep.close_failure is None:
                    ep.close_failure = failure
                else:
                    run.unreported.append(failure.error)
        return ep

    def _env_call(self, phase: Phase, name: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return self._guard.call(name, fn, *args)
        except BaseException as err:
            raise Failure(phase, Source.ENV, err) from err

    def _step_call(self) -> Callable[[dict[AgentId, Any], Any], Any]:
        """The adapter's step (:func:`~marlspec.envs.stepper`: a plain tuple where it can):
        inline when unbounded (no CallGuard frame), else guarded."""
        step = stepper(self._adapter)
        if self._guard.timeout is None:
            return step
        return functools.partial(self._guard.call, "step", step)

    def _delivery(self) -> tuple[bool, Delivery, bool, bool, Delivery, Delivery]:
        """For the step loop: whether anyone listens to ``before_step`` and its resolved
        delivery; whether anyone listens to ``after_step`` (else no StepData is built), whether
        guards check it, and its resolved delivery and check."""
        dispatcher = self._dispatcher
        return (
            dispatcher.listens(Event.BEFORE_STEP),
            dispatcher.delivery(Event.BEFORE_STEP),
            dispatcher.listens(Event.AFTER_STEP),
            dispatcher.guards(Event.AFTER_STEP),
            dispatcher.delivery(Event.AFTER_STEP),
            dispatcher.checking(Event.AFTER_STEP),
        )

    def _failed_step(
        self, failure: Failure, index: int, step: int, ep: EpisodeState, run: RunState
    ) -> EndReason:
        """Report a failed step (step scope) and end the episode."""
        recoverable = self._is_recoverable(failure)
        self._report(failure, Scope.STEP, index, step, recoverable=recoverable, run=run)
        ep.failure, ep.failure_step, ep.reported = failure, step, True
        return EndReason.FAILED

    def _steps(
        self,
        index: int,
        reset: ResetData,
        ep: EpisodeState,
        run: RunState,
    ) -> EndReason:
        # the next step's observations are this step's next_observations; what nobody reads is
        # carried as the adapter gave it (the env's own, or nothing), and every builder sets it
        # to NOT_CAPTURED (Capture), so it is never restricted or handed on
        active, state = reset.active, reset.state
        observations, infos = reset.observations, reset.infos
        capture, findings, control = self._capture, self.findings, self.control
        max_steps, returns, possible = self._max_steps, ep.returns, self._possible
        keep_obs, keep_infos = capture.keeps
        build, ask, step_env = capture.step_data_builder, self._acting.ask, self._step_call()
        starts, begin, records, guarded, (deliver, delivered), (check, checked) = self._delivery()
        step = 0
        while active:
            if control.stop_requested:  # asked for in on_episode_start or on_reset
                return EndReason.STOPPED
            if max_steps is not None and step >= max_steps:
                return EndReason.STEP_LIMIT
            findings.step = step  # its episode is set (findings.at) before the reset
            # adapters guarantee every active agent an observation and an info (API-3), so
            # equal sizes mean equal key sets: the frozen mapping itself is reused (restrict)
            if keep_obs and len(observations) != len(active):
                observations = restrict(observations, active)
            if keep_infos and len(infos) != len(active):
                infos = restrict(infos, active)
            try:
                if starts:
                    self._emit(
                        capture.step_start(index, step, active, observations, infos),
                        Phase.BEFORE_STEP,
                        begin,
                    )
                sent = ask(index, step, active, observations, infos)
                actions = freeze_actions(sent) if records else None  # before the env sees sent
                try:
                    outcome = step_env(sent, actions)  # actions: the probe's copy too
                except BaseException as err:
                    raise Failure(Phase.ENV_STEP, Source.ENV, err) from err
                (next_obs, rewards, terms, truncs, next_infos, agents, next_active, next_state,
                 extras, complete) = outcome  # fmt: skip
                # TC-2, unless the adapter found every part for these very agents (StepOutcome)
                if complete is not active and (
                    missing := outcome_findings(
                        active, rewards, terms, truncs, next_infos, next_obs
                    )
                ):
                    raise Failure(Phase.ENV_STEP, Source.ENV, ContractViolation(missing))
                if actions is not None:  # the builder masks the parts nobody declared
                    data = build(
                        index, step, active, observations, actions, rewards, terms, truncs,
                        next_infos, next_obs, agents, state, next_state, extras,
                    )  # fmt: skip
                    if guarded:
                        try:
                            check(data)
                        except BaseException as err:
                            rejected = checked(err)
                            raise _rejected(rejected) from rejected.error
            except Failure as failure:
                return self._failed_step(failure, index, step, ep, run)
            add_returns(returns, rewards, possible)
            if actions is not None:
                try:
                    deliver(data)
                except BaseException as err:  # every listener has the step: it is complete
                    ep.failure = self._delivery_failure(delivered(err), Phase.AFTER_STEP)
                    ep.failure_step, ep.steps = step, step + 1
                    return EndReason.FAILED
            step += 1
            ep.steps = step
            active, observations, infos, state = next_active, next_obs, next_infos, next_state
        return EndReason.DONE


def _rejected(err: ListenerFailed) -> Failure:
    """The failure of a record a guard rejected (a strict validator's finding)."""
    return Failure(Phase.VALIDATION, Source.VALIDATOR, err.error)


def _close_quietly(adapter: EnvAdapter) -> None:
    try:
        adapter.close()
    except Exception:  # closing an env that already failed: nothing more to report
        return
