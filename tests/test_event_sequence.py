"""The trainer's event order, asserted as exact record lists (STYLE 13).

A spy that overrides every hook records ``(event, episode, step)``; each scripted run asserts
the whole list. The completeness test fails when an event is added without updating the spy.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from marlspec import (
    Callback,
    EndReason,
    EpisodeEnd,
    EpisodeStart,
    Event,
    ExceptionInfo,
    Flush,
    RandomAgent,
    ResetData,
    RunStatus,
    StepData,
    StepStart,
    TraceRecorder,
    TrainEnd,
    Trainer,
    TrainStart,
    check_trace,
)
from marlspec.contracts.events import Phase, Scope, Source
from marlspec.trainer import HOOK_NAMES
from marlspec.trainer.hooks import hook_of

Triple = tuple[str, int | None, int | None]


class Spy(Callback):
    """Records every event it hears, in order."""

    def __init__(self) -> None:
        self.events: list[Triple] = []
        self.records: list[object] = []

    def _record(self, name: str, data: Any) -> None:
        self.events.append((name, data.episode, data.step))
        self.records.append(data)

    def on_train_start(self, data: TrainStart) -> None:
        self._record("on_train_start", data)

    def on_episode_start(self, data: EpisodeStart) -> None:
        self._record("on_episode_start", data)

    def on_reset(self, data: ResetData) -> None:
        self._record("on_reset", data)

    def before_step(self, data: StepStart) -> None:
        self._record("before_step", data)

    def after_step(self, data: StepData) -> None:
        self._record("after_step", data)

    def on_episode_end(self, data: EpisodeEnd) -> None:
        self._record("on_episode_end", data)

    def on_flush(self, data: Flush) -> None:
        self._record("on_flush", data)

    def on_train_end(self, data: TrainEnd) -> None:
        self._record("on_train_end", data)

    def on_exception(self, data: ExceptionInfo) -> None:
        self._record("on_exception", data)

    def of(self, kind: type[Any]) -> list[Any]:
        return [r for r in self.records if isinstance(r, kind)]


class RaisesIn(Callback):
    """Raises ``ValueError`` the first time ``hook`` is called."""

    def __init__(self, hook: str) -> None:
        self.hook = hook
        self.raised = False

    def _maybe(self, name: str) -> None:
        if name == self.hook and not self.raised:
            self.raised = True
            raise ValueError(f"scripted failure in {name}")

    def on_train_start(self, data: TrainStart) -> None:
        self._maybe("on_train_start")

    def on_episode_start(self, data: EpisodeStart) -> None:
        self._maybe("on_episode_start")

    def on_reset(self, data: ResetData) -> None:
        self._maybe("on_reset")

    def before_step(self, data: StepStart) -> None:
        self._maybe("before_step")

    def after_step(self, data: StepData) -> None:
        self._maybe("after_step")

    def on_episode_end(self, data: EpisodeEnd) -> None:
        self._maybe("on_episode_end")

    def on_flush(self, data: Flush) -> None:
        self._maybe("on_flush")

    def on_train_end(self, data: TrainEnd) -> None:
        self._maybe("on_train_end")

    def on_exception(self, data: ExceptionInfo) -> None:
        self._maybe("on_exception")


class TwoStepEnv(ParallelEnv):
    """Two agents; every episode ends after exactly two steps (both terminate at step 1).

    ``step_fails_at`` and ``reset_fails_in`` make ``step``/``reset`` raise ``RuntimeError``
    at that ``(episode, step)`` or in that episode.
    """

    metadata: dict[str, Any] = {"name": "two_step_v0"}  # noqa: RUF012 - PettingZoo's shape

    def __init__(
        self,
        step_fails_at: tuple[int, int] | None = None,
        reset_fails_in: int | None = None,
        reward: float = 1.0,
    ) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self.step_fails_at = step_fails_at
        self.reset_fails_in = reset_fails_in
        self.reward = reward
        self._space = spaces.Box(0.0, 2.0, shape=(1,), dtype=np.float32)
        self._episode = -1
        self._t = 0

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._space

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return spaces.Discrete(2)

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        self._episode += 1
        self._t = 0
        if self._episode == self.reset_fails_in:
            raise RuntimeError(f"reset fails in episode {self._episode}")
        self.agents = list(self.possible_agents)
        return {a: np.zeros(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, Any], ...]:
        if (self._episode, self._t) == self.step_fails_at:
            raise RuntimeError(f"step fails at {self._episode}/{self._t}")
        self._t += 1
        acting, done = list(self.agents), self._t == 2
        if done:
            self.agents = []
        return (
            {a: np.full(1, self._t, np.float32) for a in acting},
            {a: self.reward for a in acting},
            {a: done for a in acting},
            {a: False for a in acting},
            {a: {} for a in acting},
        )


def run_of(
    env: ParallelEnv,
    callbacks: list[object],
    *,
    episodes: int = 2,
    agent: object | None = None,
    **options: Any,
) -> Trainer:
    trainer = Trainer(env, agent or RandomAgent(seed=0), callbacks, validation="collect")
    trainer.run(episodes, seed=0, **options)
    return trainer


def episode(index: int, steps: int = 2) -> list[Triple]:
    """A complete episode of ``steps`` steps."""
    out: list[Triple] = [("on_episode_start", index, None), ("on_reset", index, None)]
    for step in range(steps):
        out += [("before_step", index, step), ("after_step", index, step)]
    return [*out, ("on_episode_end", index, None), ("on_flush", index, None)]


START: Triple = ("on_train_start", None, None)
END: Triple = ("on_train_end", None, None)
RUN_EXCEPTION: Triple = ("on_exception", None, None)


# -- completeness -------------------------------------------------------------------------


def hooks_overridden_by(cls: type[Callback]) -> set[str]:
    return {
        name
        for name, base in vars(Callback).items()
        if callable(base) and not name.startswith("_") and getattr(cls, name) is not base
    }


def test_the_spy_overrides_every_hook_and_there_is_one_hook_per_event() -> None:
    assert hooks_overridden_by(Spy) == {e.value for e in Event} == set(HOOK_NAMES)
    assert len(HOOK_NAMES) == len(Event)
    assert all(hook_of(Spy(), event) is not None for event in Event)


def test_the_raising_callback_overrides_every_hook_too() -> None:
    assert hooks_overridden_by(RaisesIn) == set(HOOK_NAMES)


# -- complete runs ------------------------------------------------------------------------


def test_two_scripted_episodes_emit_exactly_the_grammar_events_in_order() -> None:
    spy = Spy()
    trainer = run_of(TwoStepEnv(), [spy])
    assert spy.events == [START, *episode(0), *episode(1), END]
    assert [e.reason for e in spy.of(EpisodeEnd)] == [EndReason.DONE, EndReason.DONE]
    assert trainer.last_summary is not None
    assert trainer.last_summary.status is RunStatus.COMPLETED


def test_a_run_of_zero_episodes_emits_only_start_and_end() -> None:
    spy = Spy()
    run_of(TwoStepEnv(), [spy], episodes=0)
    assert spy.events == [START, END]


def test_two_runs_with_one_seed_emit_the_same_events() -> None:
    first, second = Spy(), Spy()
    run_of(TwoStepEnv(), [first])
    run_of(TwoStepEnv(), [second])
    assert first.events == second.events
    actions = [[dict(d.actions) for d in spy.of(StepData)] for spy in (first, second)]
    assert actions[0] == actions[1]


# -- failures -----------------------------------------------------------------------------


def test_an_env_step_raising_at_step_1_closes_the_episode_and_ends_the_run() -> None:
    spy = Spy()
    trainer = Trainer(TwoStepEnv(step_fails_at=(0, 1)), RandomAgent(seed=0), [spy])
    with pytest.raises(RuntimeError, match="step fails at 0/1"):
        trainer.run(2, seed=0)
    assert spy.events == [
        START,
        ("on_episode_start", 0, None),
        ("on_reset", 0, None),
        ("before_step", 0, 0),
        ("after_step", 0, 0),
        ("before_step", 0, 1),
        ("on_exception", 0, 1),
        ("on_episode_end", 0, None),
        ("on_flush", 0, None),
        END,
    ]
    (info,) = spy.of(ExceptionInfo)
    assert (info.scope, info.phase, info.source) == (Scope.STEP, Phase.ENV_STEP, Source.ENV)
    assert not info.recoverable
    assert [e.reason for e in spy.of(EpisodeEnd)] == [EndReason.FAILED]
    assert spy.of(TrainEnd)[0].status is RunStatus.FAILED


def test_an_env_reset_raising_is_reported_at_episode_level() -> None:
    spy = Spy()
    run_of(TwoStepEnv(reset_fails_in=1), [spy], raise_on_failure=False)
    assert spy.events == [
        START,
        *episode(0),
        ("on_episode_start", 1, None),
        ("on_exception", 1, None),
        ("on_episode_end", 1, None),
        ("on_flush", 1, None),
        END,
    ]
    (info,) = spy.of(ExceptionInfo)
    assert (info.scope, info.phase, info.source) == (Scope.EPISODE, Phase.ENV_RESET, Source.ENV)


class FailingAgent(RandomAgent):
    def get_action(self, request: Any) -> dict[str, Any]:
        if (request.episode, request.step) == (0, 1):
            raise KeyError("no action")
        return super().get_action(request)


def test_an_agent_raising_in_get_action_fails_the_step() -> None:
    spy = Spy()
    run_of(TwoStepEnv(), [spy], agent=FailingAgent(seed=0), raise_on_failure=False)
    assert spy.events == [
        START,
        ("on_episode_start", 0, None),
        ("on_reset", 0, None),
        ("before_step", 0, 0),
        ("after_step", 0, 0),
        ("before_step", 0, 1),
        ("on_exception", 0, 1),
        ("on_episode_end", 0, None),
        ("on_flush", 0, None),
        END,
    ]
    (info,) = spy.of(ExceptionInfo)
    assert (info.phase, info.source) == (Phase.GET_ACTION, Source.AGENT)


def test_a_callback_raising_in_after_step_closes_the_episode_then_reports_at_run_level() -> None:
    spy = Spy()
    trainer = Trainer(TwoStepEnv(), RandomAgent(seed=0), [spy, RaisesIn("after_step")])
    with pytest.raises(ValueError, match="scripted failure in after_step"):
        trainer.run(2, seed=0)
    assert spy.events == [
        START,
        ("on_episode_start", 0, None),
        ("on_reset", 0, None),
        ("before_step", 0, 0),
        ("after_step", 0, 0),
        ("on_episode_end", 0, None),
        ("on_flush", 0, None),
        RUN_EXCEPTION,
        END,
    ]
    (info,) = spy.of(ExceptionInfo)
    assert (info.scope, info.phase, info.source) == (Scope.RUN, Phase.AFTER_STEP, Source.CALLBACK)
    assert (info.origin_episode, info.origin_step) == (0, 0)
    assert [e.reason for e in spy.of(EpisodeEnd)] == [EndReason.FAILED]


def test_a_callback_raising_in_on_train_start_ends_the_run_before_any_episode() -> None:
    spy = Spy()
    trainer = run_of(TwoStepEnv(), [spy, RaisesIn("on_train_start")], raise_on_failure=False)
    assert spy.events == [START, RUN_EXCEPTION, END]
    (info,) = spy.of(ExceptionInfo)
    assert (info.scope, info.phase, info.source) == (
        Scope.RUN,
        Phase.TRAIN_START,
        Source.CALLBACK,
    )
    assert trainer.last_summary is not None
    assert (trainer.last_summary.status, trainer.last_summary.episodes) == (RunStatus.FAILED, 0)


class StopsAfterFirstStep(Callback):
    def on_train_start(self, data: TrainStart) -> None:
        self.control = data.control

    def after_step(self, data: StepData) -> None:
        self.control.request_stop("enough")


def test_request_stop_in_after_step_ends_the_episode_as_stopped_and_then_the_run() -> None:
    spy = Spy()
    trainer = run_of(TwoStepEnv(), [StopsAfterFirstStep(), spy])
    assert spy.events == [
        START,
        ("on_episode_start", 0, None),
        ("on_reset", 0, None),
        ("before_step", 0, 0),
        ("after_step", 0, 0),
        ("on_episode_end", 0, None),
        ("on_flush", 0, None),
        END,
    ]
    (end,) = spy.of(EpisodeEnd)
    assert end.reason == "stopped"
    assert end.reason is EndReason.STOPPED
    summary = trainer.last_summary
    assert summary is not None
    assert (summary.status, summary.stop_reason, summary.steps) == (RunStatus.STOPPED, "enough", 1)


# -- what a listener after a failing listener sees -------------------------------------------
# The dispatcher stops delivering an event at the first listener that raises, and the trainer
# then closes the scopes; so a TraceRecorder placed after that listener (and every callback
# after a strict validator that rejects a step) misses the event and writes a trace that
# ``check_trace`` rejects. These tests pin the expectation that a recorded trace stays valid.


@pytest.mark.parametrize("hook", [e.value for e in Event])
def test_a_trace_recorder_after_a_raising_callback_still_records_a_valid_trace(
    hook: str,
) -> None:
    buffer = io.StringIO()
    env = TwoStepEnv(step_fails_at=(0, 1) if hook == "on_exception" else None)
    run_of(env, [RaisesIn(hook), TraceRecorder(buffer)], raise_on_failure=False)
    report = check_trace(io.StringIO(buffer.getvalue()))
    assert report.passed, (report.findings, buffer.getvalue())


def test_a_trace_recorder_records_a_valid_trace_when_a_strict_validator_rejects_a_step() -> None:
    buffer = io.StringIO()
    trainer = Trainer(TwoStepEnv(reward=float("nan")), RandomAgent(seed=0), [TraceRecorder(buffer)])
    summary = trainer.run(1, seed=0, raise_on_failure=False)
    assert summary.status is RunStatus.FAILED
    report = check_trace(io.StringIO(buffer.getvalue()))
    assert report.passed, (report.findings, buffer.getvalue())
