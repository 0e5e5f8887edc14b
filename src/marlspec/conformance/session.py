"""The runs of one ``check_env``: how hard it looks, what the runs reached, one run.

A :class:`Session` drives the same :class:`~marlspec.trainer.trainer.Trainer` a user trains
with, on env instances the :class:`~.remote.EnvHost` builds in its child, with a
:class:`Watcher` that records the joint action of every step and which :class:`Coverage`
conditions the run reached.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from marlspec.checks.findings import Finding, FindingLog
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import AgentId, StepData
from marlspec.errors import ContractViolation, EnvCrashed, LoadError, RemoteError, StepTimeout
from marlspec.spec.clauses import Level
from marlspec.trainer.hooks import Callback
from marlspec.trainer.trainer import Trainer

from .interrupts import raise_interrupt
from .remote import EnvHost
from .script import Reproducer

__all__ = [
    "NEEDS",
    "PROFILES",
    "Coverage",
    "Profile",
    "RunResult",
    "Session",
    "StopAtFailure",
    "Watcher",
    "call_findings",
]


@dataclass(frozen=True, slots=True)
class Profile:
    """How hard ``check_env`` looks.

    Attributes:
        examples: Hypothesis examples (each a run of ``episodes`` episodes).
        episodes: episodes per example.
        max_steps: step limit per episode (long enough to reach termination or truncation for
            most envs; an episode cut by it is recorded as not having ended).
        drawn_steps: steps per episode whose actions Hypothesis draws (and shrinks); later steps
            take seeded random actions, recorded like the others.
        det_episodes: episodes per run of the determinism check.
        shrink_runs: runs the search may make after its first failure (the rest of the
            search and all the shrinking); past it, each clause keeps the smallest failure seen.
        shrink_seconds: the same budget in seconds, counted from the first failure.
    """

    examples: int
    episodes: int
    max_steps: int
    drawn_steps: int
    det_episodes: int
    shrink_runs: int = 24
    shrink_seconds: float = 4.0


PROFILES: Mapping[str, Profile] = {
    "quick": Profile(
        examples=8,
        episodes=2,
        max_steps=300,
        drawn_steps=24,
        det_episodes=2,
        shrink_runs=24,
        shrink_seconds=4.0,
    ),
    "full": Profile(
        examples=60,
        episodes=3,
        max_steps=1000,
        drawn_steps=96,
        det_episodes=3,
        shrink_runs=300,
        shrink_seconds=60.0,
    ),
}


class Coverage(enum.StrEnum):
    """What a run can reach (the value completes "no run reached ...")."""

    STEP = "a step"
    SECOND_STEP = "two consecutive steps"
    DONE = "an agent terminating or truncating"
    TERMINATION = "a termination"
    TRUNCATION = "a truncation"
    DEPARTURE = "an agent leaving while others go on"
    EPISODE_END = "the end of an episode (every agent done)"
    SECOND_EPISODE = "a second episode"
    STATE = "an env with state()"
    DETERMINISM = "the determinism runs"


NEEDS: Mapping[str, tuple[Coverage, ...]] = {
    # what only a step can show (a replay of one reset passed them)
    **dict.fromkeys(("TC-1", "TC-2", "TC-5", "TC-6", "API-5"), (Coverage.STEP,)),
    "TC-3": (Coverage.DONE,),
    "TC-4": (Coverage.SECOND_STEP,),
    "API-2": (Coverage.DEPARTURE,),
    "SP-3": (Coverage.STATE,),
    # determinism is certified over whole episodes, not over the first max_steps steps
    "DET-1": (Coverage.DETERMINISM, Coverage.EPISODE_END),
    "DET-2": (Coverage.DETERMINISM, Coverage.EPISODE_END),
    "DET-3": (Coverage.DETERMINISM, Coverage.EPISODE_END),
}
"""What a clause needs some run to have reached before it can pass (else it is skipped)."""


class Watcher(Callback):
    """Records what a run exercised, and the joint action of every step."""

    def __init__(self, seen: set[Coverage]) -> None:
        self.seen = seen
        self.episodes: list[list[Mapping[AgentId, Any]]] = []

    def on_reset(self, data: Any) -> None:
        self.episodes.append([])
        if data.episode >= 1:
            self.seen.add(Coverage.SECOND_EPISODE)

    def after_step(self, data: StepData) -> None:
        self.episodes[-1].append(dict(data.actions))
        seen = self.seen
        seen.add(Coverage.STEP)
        if data.step >= 1:
            seen.add(Coverage.SECOND_STEP)
        if data.state is not None:
            seen.add(Coverage.STATE)
        done = [a for a in data.agents if data.terminations.get(a) or data.truncations.get(a)]
        if done:
            seen.add(Coverage.DONE)
            if any(data.terminations.get(a) for a in done):
                seen.add(Coverage.TERMINATION)
            if any(data.truncations.get(a) for a in done):
                seen.add(Coverage.TRUNCATION)
            if data.next_agents:
                seen.add(Coverage.DEPARTURE)
        if not data.next_agents:
            seen.add(Coverage.EPISODE_END)


class StopAtFailure(Callback):
    """Ends a run at the first step (or reset, or env exception) with a failing finding.

    Used for the runs after the search's first failure (the shrinking): such a run is asked
    only whether its clause still fails, and the first failing step is where its reproducer is
    trimmed to anyway, so the rest of its episodes would be paid for and thrown away.
    """

    def __init__(self, strict: bool) -> None:
        self.strict = strict
        self.log: FindingLog | None = None
        self._seen = 0
        self._control: Any = None

    def on_train_start(self, data: Any) -> None:
        self._control = data.control
        self._seen = 0

    def _look(self, data: Any) -> None:
        log = self.log
        if log is None or len(log.findings) == self._seen:
            return
        new = log.findings[self._seen :]
        self._seen = len(log.findings)
        if any(self.strict or f.level is Level.MUST for f in new):
            self._control.request_stop("a clause failed")

    on_reset = _look
    after_step = _look

    def on_exception(self, data: Any) -> None:
        if self._control is not None:
            self._control.request_stop("the env raised")


@dataclass(frozen=True, slots=True)
class RunResult:
    """What one run gave.

    Attributes:
        findings: every finding of the run.
        script: the seed and every joint action taken (a failed step's included).
        crashed: whether the env process died during the run (EXC-1, ``EnvCrashed``).
    """

    findings: tuple[Finding, ...]
    script: Reproducer
    crashed: bool


def call_findings(error: BaseException, during: str) -> list[Finding]:
    """The findings of an env call that failed outside a search run (building a fresh instance,
    the API-7 probe, the determinism runs): a hang is TO-1, a crash or an exception EXC-1, a
    contract violation its own findings. An env that hangs or raises only there must not pass."""
    if isinstance(error, LoadError) and error.__cause__ is not None:  # the trainer's wrapping
        error = error.__cause__
    if isinstance(error, ContractViolation):
        return list(error.findings)
    if isinstance(error, StepTimeout):
        return [Finding("TO-1", f"{error} ({during})")]
    if isinstance(error, RemoteError):
        return [Finding("EXC-1", f"env raised {error} ({during})")]
    return [Finding("EXC-1", f"{error} ({during})")]


@dataclass(slots=True)
class Session:
    """The state of one check: its runs, what they reached, the scripts kept for later."""

    host: EnvHost
    target: str
    profile: Profile
    strict: bool
    seen: set[Coverage] = field(default_factory=set)
    warnings: dict[tuple[str, str], Finding] = field(default_factory=dict)
    passing_script: Reproducer | None = None
    any_script: Reproducer | None = None
    unexercised: dict[str, str] = field(default_factory=dict)
    """Clauses the runs reached but that do not apply to this env, with why (DET-3)."""
    hung: bool = False
    runs: int = 0
    close_failures: set[str] = field(default_factory=set)
    """The messages of the ``close()`` failures the runs reported (not repeated later)."""
    first_spec: EnvSpec | None = None
    """The spec of the first run's instance: every later one must match it (what a trainer
    rebuilding the env after a step timeout requires)."""

    def _unlike(self, spec: EnvSpec) -> Finding | None:
        """EXC-1 when a fresh instance's possible agents or spaces differ from the first's
        (the first run's instance is recorded as the first)."""
        if self.first_spec is None:
            self.first_spec = spec
            return None
        unlike = self.first_spec.unlike(spec)
        if unlike is None:
            return None
        return Finding(
            "EXC-1",
            f"a fresh instance of the env is unlike the first one: {unlike}; a factory must "
            "build the same env each time (a Trainer rebuilding it after a step timeout fails)",
        )

    def run(
        self, agent: Any, seed: int, episodes: int, *, stop_at_failure: bool = False
    ) -> RunResult:
        """Run ``episodes`` episodes from ``seed`` with ``agent`` (with ``stop_at_failure``,
        only up to the first step with a failing finding)."""
        watcher = Watcher(self.seen)
        stopper = StopAtFailure(self.strict) if stop_at_failure else None
        try:
            trainer = Trainer(
                self.host.make,
                agent,
                [watcher] if stopper is None else [watcher, stopper],
                validation="collect",
                max_steps=self.profile.max_steps,
                recoverable=(),  # a hang ends the run: another episode would cost another timeout
            )
        except (StepTimeout, EnvCrashed, LoadError) as err:  # this run's instance: not built
            self.runs += 1
            found = tuple(call_findings(err, "building a fresh instance"))
            unbuilt = Reproducer(self.target, seed, (), max_steps=self.profile.max_steps)
            cause = err.__cause__ if isinstance(err, LoadError) else err
            return RunResult(found, unbuilt, isinstance(cause, EnvCrashed))
        if stopper is not None:
            stopper.log = trainer.findings
        unlike = self._unlike(trainer.env_spec)
        try:
            summary = trainer.run(episodes=episodes, seed=seed, raise_on_failure=False)
        finally:
            trainer.close()
        self.runs += 1
        findings = summary.findings if unlike is None else (*summary.findings, unlike)
        findings += tuple(getattr(agent, "findings", ()))  # the acting agent's own (API-9)
        failure = self.host.take_close_failure()
        if failure is not None:  # TO-1 and EXC-1 cover close(): the trainer closes its env
            last = summary.episodes - 1 if summary.episodes else None
            findings += (replace(failure, episode=last),)
            self.close_failures.add(failure.message)
        # the run is counted and its close() taken (also for Hypothesis's StopTest, which the
        # drawing agent raises when a replay runs out of data), then an interrupt goes on up
        raise_interrupt(summary)
        given = getattr(agent, "episodes", None)  # the drawing agent keeps failed steps too
        recorded = given if isinstance(given, list) else watcher.episodes
        script = Reproducer(
            self.target,
            seed,
            tuple(tuple(e) for e in recorded),
            max_steps=self.profile.max_steps,
        )
        crashed = any(isinstance(info.error, EnvCrashed) for info in summary.exceptions)
        return RunResult(findings, script, crashed)

    def failing(self, findings: tuple[Finding, ...]) -> list[Finding]:
        """The findings that fail the verdict; SHOULD findings are kept as warnings too."""
        for f in findings:
            if f.level is Level.SHOULD:
                self.warnings.setdefault((f.clause, f.message), f)
        return [f for f in findings if self.strict or f.level is Level.MUST]
