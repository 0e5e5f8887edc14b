"""The paper's Fig. 2 experiment: QMIX on the embedded ROS 2 sim, async vs sequential learner.

For every control rate x learner placement, :func:`run_experiment` starts the built-in sim (its
own process, a real rclpy graph over FastDDS, committing at that rate on the steady clock),
trains QMIX on it with the connector env, and records one CSV row per reset and step
(:data:`CSV_COLUMNS`): the mean action_age over the agents and each agent's, the step's stability
signal (the worst over its agents), whether a learner update ran between the step's observation
and its action, and the parameter version the action used. :class:`RunResult` summarises a run.

The update cost is real: the experiment's QMIX unrolls a GRU of ``hidden`` units over
``batch_size`` sampled episodes of ``steps`` steps, one update every ``update_every``
transitions, requested on the action path (``after_step``); each update's wall time is measured
and reported. Nothing here imports torch, rclpy or matplotlib at import time.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import AgentId, ResetData, StepData, TrainEnd
from marlspec.errors import LoadError
from marlspec.ros.config import _MAX_COMMIT_RATE, ConnectorConfig
from marlspec.trainer.hooks import Callback

if TYPE_CHECKING:
    from .agent import TimedQMIX

__all__ = [
    "CSV_COLUMNS",
    "MAX_RATE",
    "MIN_RATE",
    "MODES",
    "ExperimentConfig",
    "RunResult",
    "StepLog",
    "StepRecord",
    "csv_columns",
    "rate_label",
    "rate_problem",
    "read_records",
    "run_experiment",
    "run_one",
    "summarise",
]

MODES: tuple[str, ...] = ("async", "sequential", "sync", "process")
"""The learner placements QMIX offers (``QMIXConfig.learner``)."""

MAX_RATE: float = _MAX_COMMIT_RATE
"""The fastest control rate, Hz: the built-in sim's own bound (``SimConfig.rate``)."""
MIN_RATE: float = 1.0 / ConnectorConfig(robots=("robot_0",)).step_timeout
"""Rates must be over this, Hz: a commit period shorter than the connector's step timeout
(``ConnectorConfig.step_timeout``, 2 s); at a slower rate every step times out."""


def rate_problem(rate: float) -> str | None:
    """Why ``rate`` is no control rate of the experiment (``None``: it is one)."""
    if math.isfinite(rate) and MIN_RATE < rate <= MAX_RATE:
        return None
    return f"a rate must be a number of Hz over {MIN_RATE:g} and at most {MAX_RATE:g}, got {rate!r}"


def rate_label(rate: float) -> str:
    """``rate`` as the CSV names, the table and the figure show it: ``{rate:g}`` (``10``,
    ``12.5``), or every digit where that would stand for another rate too (``10.0000001``), so
    that two rates never share a CSV."""
    short = f"{rate:g}"
    return short if float(short) == rate else repr(rate)


def _partial_path(path: Path) -> Path:
    """Where the file ``path`` is written until it is complete (then renamed to ``path``)."""
    return path.with_name(f".{path.name}.partial")


CSV_COLUMNS: tuple[str, ...] = (
    "episode",
    "step",
    "target",
    "mean_action_age",
    "stability",
    "update_in_progress",
    "learner_version",
    "updates_done",
    "time_s",
)
"""The columns of a run's CSV, in order, with one ``age_<robot>`` column per robot inserted
after ``mean_action_age`` (:func:`csv_columns`). Reset rows have an empty ``step`` and ages and
stability ``-1``; ``update_in_progress`` is ``y`` or ``n``."""


def csv_columns(robots: Sequence[str]) -> tuple[str, ...]:
    """The CSV header of a run with these robots."""
    at = CSV_COLUMNS.index("mean_action_age") + 1
    return (*CSV_COLUMNS[:at], *(f"age_{r}" for r in robots), *CSV_COLUMNS[at:])


@dataclass(frozen=True, slots=True)
class ExperimentConfig:
    """What to run (every rate x mode) and how big the learner is.

    Raises:
        ValueError: for a rate that is not over :data:`MIN_RATE` and at most :data:`MAX_RATE`
            Hz, an unknown mode, fewer than one robot, episode, step or batch, naming the
            value.
    """

    rates: tuple[float, ...] = (10.0, 20.0)
    """Control rates, Hz: the sim commits this often on the steady clock."""
    modes: tuple[str, ...] = ("async", "sequential")
    """Learner placements, in the figure's column order."""
    robots: int = 3
    episodes: int = 3
    steps: int = 100
    """Steps per episode (the task's ``max_steps``)."""
    seed: int = 0
    batch_size: int = 32
    """Episodes per update (pymarl's 32)."""
    hidden: int = 64
    """GRU width of the agent network (pymarl's 64). With 32 episodes of 100 steps one update
    takes a few commit periods here (``docs/qmix.md`` has the measured times)."""
    update_every: int = 4
    """Transitions between update requests (from the first stored episode on)."""
    out: Path = Path("action-age")

    def __post_init__(self) -> None:
        if not self.rates:
            raise ValueError("--rates needs at least one rate")
        for rate in self.rates:
            if (problem := rate_problem(rate)) is not None:
                raise ValueError(problem)
        if not self.modes:
            raise ValueError("--modes needs at least one mode")
        for mode in self.modes:
            if mode not in MODES:
                raise ValueError(f"unknown mode {mode!r}; known: {', '.join(MODES)}")
        for name in ("robots", "episodes", "steps", "batch_size", "hidden", "update_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")

    def csv_path(self, mode: str, rate: float) -> Path:
        """Where the run of ``mode`` at ``rate`` writes its CSV (:func:`rate_label`: two rates
        never share one)."""
        return self.out / f"action_age_{mode}_{rate_label(rate)}hz.csv"


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One CSV row: a reset (``step`` is ``None``) or a step."""

    episode: int
    step: int | None
    target: int
    ages: dict[AgentId, int]
    stability: int
    update_in_progress: bool
    version: int
    updates_done: int
    time_s: float

    @property
    def mean_age(self) -> float | None:
        """The mean action_age over the step's agents (``None`` on a reset)."""
        return sum(self.ages.values()) / len(self.ages) if self.ages else None


class StepLog(Callback):
    """Records a :class:`StepRecord` per reset and step and writes them as CSV as they come.

    The rows go to a temporary file next to ``path`` (``.<name>.partial``, flushed at each
    reset and each ``on_flush``); :meth:`finish`
    renames it to ``path`` once the run is over, :meth:`discard` removes it (an interrupted or
    failed run leaves no CSV of its own, and an earlier run's ``path`` untouched).

    Args:
        agent: the experiment's QMIX (read for the learner's state at each action).
        robots: the robot names, in column order.
        path: the CSV file.

    Raises:
        LoadError: the file cannot be created (one line naming it).
    """

    def __init__(self, agent: TimedQMIX, robots: Sequence[str], path: Path) -> None:
        self.agent = agent
        self.robots = tuple(robots)
        self.path = path
        self.records: list[StepRecord] = []
        self._start = time.monotonic()
        self._partial = _partial_path(path)
        self._error: OSError | None = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._handle: IO[str] | None = self._partial.open("w", newline="", encoding="utf-8")
        except OSError as err:
            raise LoadError(_cannot_write(path, err)) from None
        self._writer = csv.writer(self._handle)
        self._write(csv_columns(self.robots))

    def _write(self, row: Sequence[object]) -> None:
        if self._handle is None:
            return
        try:
            self._writer.writerow(row)
        except OSError as err:  # a full disk: the records go on, the file is given up
            self._fail(err)

    def _fail(self, err: OSError) -> None:
        self._error = self._error or err
        self.close()

    def _add(self, record: StepRecord) -> None:
        self.records.append(record)
        mean = record.mean_age
        if self._handle is None:
            return
        self._write(
            [
                record.episode,
                "" if record.step is None else record.step,
                record.target,
                "" if mean is None else f"{mean:.4f}",
                *(record.ages.get(robot, "") for robot in self.robots),
                record.stability,
                "y" if record.update_in_progress else "n",
                record.version,
                record.updates_done,
                f"{record.time_s:.4f}",
            ]
        )

    def on_reset(self, data: ResetData) -> None:
        from marlspec.ros import CommitMilestone

        milestone = data.extras.get(CommitMilestone)
        learner = self.agent.learner
        self._add(
            StepRecord(
                data.episode,
                None,
                -1 if milestone is None else milestone.target,
                {},
                -1,
                learner.running,
                self.agent.version,
                learner.done,
                time.monotonic() - self._start,
            )
        )
        self.on_flush(data)  # an episode begins: its start is on disk (a run can be watched)

    def after_step(self, data: StepData) -> None:
        from marlspec.ros import ActionAge, CommitMilestone

        age = data.extras.get(ActionAge)
        milestone = data.extras.get(CommitMilestone)
        context = self.agent.last_action
        self._add(
            StepRecord(
                data.episode,
                data.step,
                -1 if milestone is None else milestone.target,
                {} if age is None else dict(age.age),
                -1 if age is None else int(age.signal),
                context.update_in_progress,
                context.version,
                context.updates_done,
                time.monotonic() - self._start,
            )
        )

    def on_flush(self, data: object) -> None:
        if self._handle is not None:
            try:
                self._handle.flush()
            except OSError as err:
                self._fail(err)

    def on_train_end(self, data: TrainEnd) -> None:
        self.close()

    def close(self) -> None:
        """Close the temporary CSV file (idempotent)."""
        handle, self._handle = self._handle, None
        if handle is not None:
            try:
                handle.close()
            except OSError as err:
                self._error = self._error or err

    def finish(self) -> None:
        """Close the file and rename it to ``path`` (the run is over).

        Raises:
            LoadError: a row could not be written, or the file not renamed (one line).
        """
        self.close()
        if self._error is None:
            try:
                os.replace(self._partial, self.path)
                return
            except OSError as err:
                self._error = err
        self.discard()
        raise LoadError(_cannot_write(self.path, self._error))

    def discard(self) -> None:
        """Close the file and remove it (the run did not end): ``path`` is left as it was."""
        self.close()
        with contextlib.suppress(OSError):
            self._partial.unlink(missing_ok=True)


def _cannot_write(path: Path, err: OSError) -> str:
    return f"cannot write {path}: {err.strerror or err}"


def read_records(path: Path) -> list[StepRecord]:
    """The records of a run's CSV, as :class:`StepLog` wrote them.

    Raises:
        ValueError: for a file that is not such a CSV, naming the first bad row.
        OSError: when it cannot be read.
    """
    with path.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or tuple(header[: len(CSV_COLUMNS[:4])]) != CSV_COLUMNS[:4]:
            raise ValueError(f"{path} is not an action-age CSV (header {header!r})")
        at = CSV_COLUMNS.index("mean_action_age") + 1
        robots = [name.removeprefix("age_") for name in header[at : len(header) - 5]]
        if csv_columns(robots) != tuple(header):
            raise ValueError(f"{path} is not an action-age CSV (header {header!r})")
        records = []
        for line, row in enumerate(reader, start=2):
            try:
                ages = {
                    r: int(v) for r, v in zip(robots, row[at : at + len(robots)], strict=True) if v
                }
                stability, update, version, done, seconds = row[at + len(robots) :]
                records.append(
                    StepRecord(
                        int(row[0]),
                        int(row[1]) if row[1] else None,
                        int(row[2]),
                        ages,
                        int(stability),
                        {"y": True, "n": False}[update],
                        int(version),
                        int(done),
                        float(seconds),
                    )
                )
            except (ValueError, KeyError, IndexError) as err:
                raise ValueError(f"{path}, line {line}: not an action-age row ({err})") from None
        return records


@dataclass(frozen=True)
class RunResult:
    """The summary of one run (one rate x mode), as the table and the JSON show it.

    ``stability`` counts steps by their signal (resets count as ``-1``); action_age figures are
    over agent-steps; update times are wall clock, on whichever thread ran the update.
    """

    mode: str
    rate: float
    robots: int
    episodes: int
    steps: int
    status: str
    violations: int
    mean_action_age: float | None
    p95_action_age: float | None
    max_action_age: int | None
    mean_action_age_updating: float | None
    """Mean action_age over the agent-steps whose action overlapped an update."""
    stability: dict[int, int]
    truncated_episodes: int
    updates: int
    dropped_updates: int
    mean_update_ms: float | None
    p95_update_ms: float | None
    update_periods: float | None
    """Mean update time in commit periods (``mean_update_ms * rate / 1000``)."""
    wall_s: float
    csv: str
    records: list[StepRecord] = field(default_factory=list, repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        """The JSON row (every field but ``records``; stability levels as string keys)."""
        return {
            "mode": self.mode,
            "rate": self.rate,
            "robots": self.robots,
            "episodes": self.episodes,
            "steps": self.steps,
            "status": self.status,
            "violations": self.violations,
            "mean_action_age": _rounded(self.mean_action_age),
            "p95_action_age": _rounded(self.p95_action_age),
            "max_action_age": self.max_action_age,
            "mean_action_age_updating": _rounded(self.mean_action_age_updating),
            "stability": {str(level): self.stability.get(level, 0) for level in (-1, 0, 1, 2)},
            "truncated_episodes": self.truncated_episodes,
            "updates": self.updates,
            "dropped_updates": self.dropped_updates,
            "mean_update_ms": _rounded(self.mean_update_ms, 1),
            "p95_update_ms": _rounded(self.p95_update_ms, 1),
            "update_periods": _rounded(self.update_periods, 2),
            "wall_s": round(self.wall_s, 1),
            "csv": self.csv,
        }


def _rounded(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def summarise(
    records: Sequence[StepRecord], update_seconds: Sequence[float], rate: float
) -> dict[str, Any]:
    """The action_age, stability and update figures of one run's records."""
    ages = np.array([a for r in records for a in r.ages.values()], dtype=float)
    updating = [a for r in records if r.update_in_progress for a in r.ages.values()]
    steps = [r for r in records if r.step is not None]
    stability = {level: 0 for level in (-1, 0, 1, 2)}
    for r in records:
        stability[r.stability] = stability.get(r.stability, 0) + 1
    truncated = {r.episode for r in steps if r.stability == 2}
    ms = np.array(update_seconds, dtype=float) * 1e3
    mean_ms = float(ms.mean()) if ms.size else None
    return {
        "steps": len(steps),
        "mean_action_age": float(ages.mean()) if ages.size else None,
        "p95_action_age": float(np.percentile(ages, 95)) if ages.size else None,
        "max_action_age": int(ages.max()) if ages.size else None,
        "mean_action_age_updating": float(np.mean(updating)) if updating else None,
        "stability": stability,
        "truncated_episodes": len(truncated),
        "mean_update_ms": mean_ms,
        "p95_update_ms": float(np.percentile(ms, 95)) if ms.size else None,
        "update_periods": None if mean_ms is None else mean_ms * rate / 1e3,
    }


# -- running ------------------------------------------------------------------------------

Progress = Callable[[str, int], Callable[[], None]]
"""``progress(label, total_steps)`` starts a run's bar and returns the per-step advance."""


class _Advance(Callback):
    def __init__(self, advance: Callable[[], None]) -> None:
        self.advance = advance

    def after_step(self, data: StepData) -> None:
        self.advance()


def ros_spec(robots: Sequence[str]) -> EnvSpec:
    """The connector env's agent ids and spaces, without starting a graph (the task's)."""
    from marlspec.ros.config import TaskConfig
    from marlspec.ros.task import GoalTask

    task = GoalTask(TaskConfig(), tuple(robots))
    return EnvSpec(
        tuple(robots),
        dict.fromkeys(robots, task.observation_space),
        dict.fromkeys(robots, task.action_space),
    )


class _SimEnv:
    """The env factory of a run: the connector on a fresh built-in sim (named by its rate in
    the trainer's messages, not as a lambda at an address)."""

    def __init__(self, sim: Any, steps: int) -> None:
        self.sim = sim
        self.steps = steps

    def __call__(self) -> Any:
        from marlspec.ros import embedded_env

        return embedded_env(self.sim, max_steps=self.steps)

    def __repr__(self) -> str:
        return f"(the built-in sim at {rate_label(self.sim.rate)} Hz)"


def run_one(
    config: ExperimentConfig, rate: float, mode: str, progress: Progress | None = None
) -> RunResult:
    """Train QMIX with learner ``mode`` on the built-in sim committing at ``rate`` Hz.

    Raises:
        RosUnavailable, TorchUnavailable: without rclpy or torch (``LoadError``s).
        LoadError: the CSV cannot be written (then none is left at its path: an earlier one
            there stays as it was, as after an interrupted run).
    """
    from marlspec.agents.qmix import QMIXConfig
    from marlspec.agents.qmix_process import ProcessLearner
    from marlspec.checks.findings import Mode
    from marlspec.ros import RosValidator, SimConfig
    from marlspec.trainer.trainer import Trainer

    from .agent import TimedQMIX

    sim = SimConfig(robots=config.robots, rate=rate, seed=config.seed)
    robots = sim.robot_names
    agent = TimedQMIX(
        ros_spec(robots),
        QMIXConfig(
            learner=mode,
            rnn_hidden_dim=config.hidden,
            batch_size=config.batch_size,
            learning_starts=1,
            update_every_steps=config.update_every,
            epsilon_anneal_steps=config.episodes * config.steps,
            seed=config.seed,
            learner_threads=1,
        ),
    )
    csv_path = config.csv_path(mode, rate)
    try:
        log = StepLog(agent, robots, csv_path)
    except BaseException:
        agent.learner.close()
        raise
    callbacks: list[Callback] = [RosValidator(), log]
    if progress is not None:
        callbacks.append(
            _Advance(progress(f"{mode} at {rate_label(rate)} Hz", config.episodes * config.steps))
        )
    started = time.monotonic()
    ended = False
    try:
        if isinstance(agent.learner, ProcessLearner):  # it drops requests until torch is in:
            agent.learner.launch()  # start it before the run, so that the run's updates are real
            agent.learner.wait_ready()
            started = time.monotonic()
        with Trainer(_SimEnv(sim, config.steps), agent, callbacks, validation=Mode.COLLECT) as t:
            summary = t.run(episodes=config.episodes, seed=config.seed, raise_on_failure=False)
        ended = True
    finally:
        try:
            if ended:
                log.finish()  # the CSV takes its name once the run is over, not before
            else:
                log.discard()
        finally:
            agent.learner.close()
    figures = summarise(log.records, agent.update_times(), rate)
    return RunResult(
        mode=mode,
        rate=rate,
        robots=config.robots,
        episodes=summary.episodes,
        status=summary.status.value,
        violations=len(summary.violations),
        updates=agent.updates,
        dropped_updates=agent.learner.dropped,
        wall_s=time.monotonic() - started,
        csv=str(csv_path),
        records=log.records,
        **figures,
    )


def run_experiment(config: ExperimentConfig, progress: Progress | None = None) -> list[RunResult]:
    """Every rate x mode of ``config``, rate by rate, in the order given."""
    config.out.mkdir(parents=True, exist_ok=True)
    return [run_one(config, rate, mode, progress) for rate in config.rates for mode in config.modes]
