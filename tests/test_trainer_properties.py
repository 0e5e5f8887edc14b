"""Properties of the trainer, driven by a PettingZoo ParallelEnv whose script Hypothesis draws.

The script fixes how many agents there are, when each one leaves (terminates or truncates at a
drawn step, or stays until ``max_cycles``), and at most one fault at a drawn ``(episode, step)``:
``step`` raises, ``reset`` raises, or ``step`` hangs (it blocks on a ``threading.Event`` that the
example sets when it ends, so nothing sleeps). From the script the tests derive the exact trace
and summary the trainer must produce.
"""

from __future__ import annotations

import io
import json
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import Triple, oracle_reason
from pettingzoo.utils.env import ParallelEnv

from marlspec import (
    Callback,
    ExceptionInfo,
    RandomAgent,
    RunStatus,
    RunSummary,
    StepData,
    StepTimeout,
    TraceRecorder,
    Trainer,
    check_trace,
)
from marlspec.contracts.events import Phase, Scope, Source

STEP_TIMEOUT = 0.2
"""Seconds a hanging step costs; keep hang examples few."""

# -- the script ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Departure:
    """How one agent leaves: ``"terminate"`` or ``"truncate"`` at ``step``, or ``"never"``."""

    kind: str
    step: int


@dataclass(frozen=True, slots=True)
class Fault:
    """``"step_raises"``, ``"reset_raises"`` or ``"step_hangs"`` at ``(episode, step)``."""

    kind: str
    episode: int
    step: int


@dataclass(frozen=True, slots=True)
class Script:
    """What the env does; every episode plays the same way."""

    departures: tuple[Departure, ...]
    max_cycles: int
    episodes: int
    fault: Fault | None
    factory: bool

    @property
    def agents(self) -> list[str]:
        return [f"agent_{i}" for i in range(len(self.departures))]

    def leaves_at(self, index: int) -> int:
        """The step at which agent ``index`` terminates or truncates."""
        departure = self.departures[index]
        if departure.kind == "never":
            return self.max_cycles - 1
        return min(departure.step, self.max_cycles - 1)

    @property
    def length(self) -> int:
        """Steps in a complete episode."""
        return max(self.leaves_at(i) for i in range(len(self.departures))) + 1

    def fault_in(self, episode: int) -> Fault | None:
        """The fault that fires in ``episode``, if one does."""
        fault = self.fault
        if fault is None or fault.episode != episode:
            return None
        if fault.kind != "reset_raises" and fault.step >= self.length:
            return None  # the episode ends before the faulty step
        return fault

    def fired(self) -> Fault | None:
        """The fault that fires during the run, if any."""
        return next((f for e in range(self.episodes) if (f := self.fault_in(e)) is not None), None)


def expected_trace(script: Script) -> list[Triple]:
    """The events the trainer must emit for ``script``."""
    out: list[Triple] = [("on_train_start", None, None)]
    for episode in range(script.episodes):
        fault = script.fault_in(episode)
        out.append(("on_episode_start", episode, None))
        if fault is not None and fault.kind == "reset_raises":
            out.append(("on_exception", episode, None))
        else:
            out.append(("on_reset", episode, None))
            for step in range(script.length):
                out.append(("before_step", episode, step))
                if fault is not None and fault.step == step:
                    out.append(("on_exception", episode, step))
                    break
                out.append(("after_step", episode, step))
        out += [("on_episode_end", episode, None), ("on_flush", episode, None)]
        if fault is not None and not (fault.kind == "step_hangs" and script.factory):
            break
    out.append(("on_train_end", None, None))
    return out


# -- the env ------------------------------------------------------------------------------


@dataclass
class Harness:
    """State shared by every env built for one example (a factory may build several)."""

    script: Script
    resets: int = 0
    fired: bool = False
    release: threading.Event = field(default_factory=threading.Event)


class ScriptedEnv(ParallelEnv):
    """A ParallelEnv that plays ``harness.script``."""

    metadata: dict[str, Any] = {"name": "scripted_v0"}  # noqa: RUF012 - PettingZoo's shape

    def __init__(self, harness: Harness) -> None:
        self.harness = harness
        self.script = harness.script
        self.possible_agents = self.script.agents
        self.agents: list[str] = []
        self._obs_space = spaces.Box(0.0, 100.0, shape=(2,), dtype=np.float32)
        self._act_space = spaces.Discrete(3)
        self._episode = -1
        self._t = 0

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self._act_space

    def _fault(self, kinds: tuple[str, ...]) -> Fault | None:
        fault = self.script.fault_in(self._episode)
        if fault is None or fault.kind not in kinds or self.harness.fired:
            return None
        if fault.kind != "reset_raises" and fault.step != self._t:
            return None
        self.harness.fired = True
        return fault

    def _observe(self, agent: str) -> np.ndarray:
        return np.array([self._t, self.possible_agents.index(agent)], dtype=np.float32)

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        self._episode = self.harness.resets
        self.harness.resets += 1
        self._t = 0
        if self._fault(("reset_raises",)) is not None:
            raise RuntimeError(f"scripted reset failure in episode {self._episode}")
        self.agents = list(self.possible_agents)
        return {a: self._observe(a) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict[str, Any], ...]:
        fault = self._fault(("step_raises", "step_hangs"))
        if fault is not None:
            if fault.kind == "step_hangs":
                self.harness.release.wait()
            raise RuntimeError(f"scripted step failure at {self._episode}/{self._t}")
        t, acting = self._t, list(self.agents)
        terminations, truncations = {}, {}
        for agent in acting:
            index = self.possible_agents.index(agent)
            leaves = self.script.leaves_at(index) == t
            kind = self.script.departures[index].kind
            terminations[agent] = leaves and kind == "terminate"
            truncations[agent] = leaves and not terminations[agent]
        self._t += 1
        observations = {a: self._observe(a) for a in acting}
        self.agents = [a for a in acting if not (terminations[a] or truncations[a])]
        rewards = {a: 1.0 for a in acting}
        return observations, rewards, terminations, truncations, {a: {} for a in acting}


@contextmanager
def harness_for(script: Script) -> Iterator[Harness]:
    """A harness whose hanging step is released when the example ends."""
    harness = Harness(script)
    try:
        yield harness
    finally:
        harness.release.set()


# -- strategies ---------------------------------------------------------------------------

departures = st.builds(
    Departure, st.sampled_from(["terminate", "truncate", "never"]), st.integers(0, 6)
)


@st.composite
def scripts(draw: st.DrawFn, *, hang: bool = False) -> Script:
    """Scripts with a raising fault (or none) that may miss; with ``hang``, one hang that fires."""
    base = Script(
        departures=tuple(draw(st.lists(departures, min_size=1, max_size=4))),
        max_cycles=draw(st.integers(1, 6)),
        episodes=draw(st.integers(1, 3)),
        fault=None,
        factory=draw(st.booleans()),
    )
    if hang:
        fault: Fault | None = Fault(
            "step_hangs",
            draw(st.integers(0, base.episodes - 1)),
            draw(st.integers(0, base.length - 1)),
        )
    else:
        fault = draw(
            st.none()
            | st.builds(
                Fault,
                st.sampled_from(["step_raises", "reset_raises"]),
                st.integers(0, 3),
                st.integers(0, 6),
            )
        )
    return Script(base.departures, base.max_cycles, base.episodes, fault, base.factory)


# -- running ------------------------------------------------------------------------------


class Spy(Callback):
    """Keeps every transition and every exception report."""

    def __init__(self) -> None:
        self.steps: list[StepData] = []
        self.exceptions: list[ExceptionInfo] = []

    def after_step(self, data: StepData) -> None:
        self.steps.append(data)

    def on_exception(self, data: ExceptionInfo) -> None:
        self.exceptions.append(data)


@dataclass(frozen=True, slots=True)
class Outcome:
    summary: RunSummary
    text: str
    spy: Spy

    @property
    def trace(self) -> list[Triple]:
        lines = [json.loads(line) for line in self.text.splitlines()]
        return [(r["event"], r["episode"], r["step"]) for r in lines]


def drive(script: Script) -> Outcome:
    """Run the trainer over ``script`` with a trace recorder and a spy."""
    buffer, spy = io.StringIO(), Spy()
    with harness_for(script) as harness:
        env: Any = (lambda: ScriptedEnv(harness)) if script.factory else ScriptedEnv(harness)
        timeout = STEP_TIMEOUT if script.fault and script.fault.kind == "step_hangs" else None
        with Trainer(
            env,
            RandomAgent(seed=0),
            [TraceRecorder(buffer), spy],
            validation="collect",
            step_timeout=timeout,
        ) as trainer:
            summary = trainer.run(script.episodes, seed=0, raise_on_failure=False)
    return Outcome(summary, buffer.getvalue(), spy)


def assert_trace_is_valid_and_expected(outcome: Outcome, script: Script) -> None:
    report = check_trace(io.StringIO(outcome.text))
    assert report.passed, report.findings
    assert oracle_reason(outcome.trace) is None
    assert outcome.trace == expected_trace(script)


# -- properties ---------------------------------------------------------------------------


@settings(max_examples=60)
@given(scripts())
def test_a_scripted_run_records_the_expected_trace_which_passes_the_checker_and_the_oracle(
    script: Script,
) -> None:
    assert_trace_is_valid_and_expected(drive(script), script)


@settings(max_examples=60)
@given(scripts())
def test_every_transition_covers_exactly_its_agents_and_done_agents_leave(
    script: Script,
) -> None:
    outcome = drive(script)
    for data in outcome.spy.steps:
        agents = set(data.agents)
        assert agents == {
            a for i, a in enumerate(script.agents) if script.leaves_at(i) >= data.step
        }
        assert set(data.actions) == agents
        assert set(data.observations) == agents
        for part in (
            data.rewards,
            data.terminations,
            data.truncations,
            data.infos,
            data.next_observations,
        ):
            assert set(part) >= agents
        for agent in data.agents:
            assert data.done(agent) == (agent not in data.next_agents)
        assert set(data.next_agents) <= agents


@settings(max_examples=60)
@given(scripts())
def test_the_summary_says_how_a_scripted_run_ended(script: Script) -> None:
    outcome = drive(script)
    summary, trace = outcome.summary, outcome.trace
    fault = script.fired()
    assert summary.episodes == sum(e == "on_episode_start" for e, _, _ in trace)
    assert summary.steps == sum(e == "after_step" for e, _, _ in trace) == len(outcome.spy.steps)
    if fault is None:
        assert summary.status is RunStatus.COMPLETED
        assert summary.findings == summary.exceptions == ()
        assert summary.episodes == script.episodes
        return
    assert summary.status is RunStatus.FAILED
    assert [f.clause for f in summary.findings] == ["EXC-1"]
    assert len(summary.exceptions) == 1
    info = summary.exceptions[0]
    assert outcome.spy.exceptions == [info]
    assert info.source is Source.ENV
    assert type(info.error) is RuntimeError
    assert not info.recoverable
    assert info.origin_episode == fault.episode
    if fault.kind == "reset_raises":
        assert (info.phase, info.scope, info.step) == (Phase.ENV_RESET, Scope.EPISODE, None)
    else:
        assert (info.phase, info.scope, info.step) == (Phase.ENV_STEP, Scope.STEP, fault.step)


@settings(max_examples=25)
@given(scripts(hang=True))
def test_a_hanging_step_times_out_and_the_run_goes_on_when_the_env_has_a_factory(
    script: Script,
) -> None:
    outcome = drive(script)
    assert_trace_is_valid_and_expected(outcome, script)
    summary, fault = outcome.summary, script.fault
    assert fault is not None
    assert [f.clause for f in summary.findings] == ["TO-1"]
    assert len(summary.exceptions) == 1
    info = summary.exceptions[0]
    assert isinstance(info.error, StepTimeout)
    assert info.recoverable
    assert (info.source, info.phase, info.scope) == (Source.ENV, Phase.ENV_STEP, Scope.STEP)
    assert (info.episode, info.step) == (fault.episode, fault.step)
    if script.factory:
        assert summary.status is RunStatus.COMPLETED
        assert summary.episodes == script.episodes
    else:
        assert summary.status is RunStatus.TIMED_OUT
        assert summary.episodes == fault.episode + 1
