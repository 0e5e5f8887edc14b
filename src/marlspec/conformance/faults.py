"""check_faults: certify a ROS 2 connector env under injected faults (``marlspec check --faults``).

For each cell of the profile (a fault kind at an intensity, :mod:`.fault_matrix`) the target
runs in its own env child (:class:`~.remote.EnvHost`) with a fault plan in its environment
(:mod:`marlspec.ros.injection`): every connector it builds attaches through a fault relay
between its sim and its node. The same :class:`~marlspec.trainer.trainer.Trainer` that trains
drives it, with every validator and :class:`~marlspec.ros.validate.RosValidator`, for a faulty
episode and then the episode after the faults stop. The cell is certified on:

- TO-1: every step returns or raises the connector's ``StepTimeout`` within its ``step_timeout``
  + 0.5 s (a call the checker must kill is a hang);
- ROS-1, ROS-3 (and every other clause a validator checks): no transition from a stale,
  duplicated or pre-reset message; EV: the event trace stays grammatical;
- ROS-6: nothing left running after a timeout or a close; ROS-7: the episode after the faults
  is clean.

A connector that refuses a message whose commit goes back (ROS-2, a reordering relay) has
done its job: that is a refusal in the matrix, not a violation, except in the episode after
the faults.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

from marlspec._clock import Clock
from marlspec.agents.random import RandomAgent
from marlspec.checks.findings import Finding, FindingLog, Mode
from marlspec.errors import ContractViolation, EnvCrashed, LoadError, RemoteError, StepTimeout
from marlspec.ros.injection import PLAN_VAR, FaultPlan, FaultProbe
from marlspec.ros.validate import RosValidator
from marlspec.spec.clauses import CLAUSES, Level
from marlspec.trainer.hooks import Callback
from marlspec.trainer.trainer import Trainer

from .fault_matrix import CellResult, FaultCell, FaultReproducer, cell_checks, cells_for
from .interrupts import raise_interrupt
from .remote import EnvHost
from .report import CheckResult, CheckStatus, Report, group_findings
from .session import call_findings
from .targets import factory_name, one_line

__all__ = ["FAULT_CLAUSES", "STEP_TIMEOUT", "check_cells", "check_faults"]

FAULT_CLAUSES: tuple[str, ...] = (
    "TO-1",
    "ROS-1",
    "ROS-3",
    "ROS-6",
    "ROS-7",
    "EV-1",
    "EV-2",
    "EV-3",
    "EXC-1",
)
"""The clauses every fault check reports a row for (any other clause a validator finds gets a
row of its own)."""

STEP_TIMEOUT = 1.0
"""The connector's ``step_timeout`` during a fault check, s."""
SLACK_S = 0.5
"""How much later than ``step_timeout`` a step may return or raise (TO-1)."""
_KILL_AFTER_S = 3.0
"""The checker kills a step call this long after ``step_timeout`` (a hang)."""
_BOUNDS = {"make": 120.0, "reset": 60.0, "close": 30.0}
"""The checker's bounds of the other calls, s (building starts a sim and a relay)."""


class _FaultHost(EnvHost):
    """An :class:`EnvHost` whose bound depends on the call (a step's is short)."""

    def __init__(self, target: str | None, factory: Any, step_timeout: float, env: Any) -> None:
        super().__init__(target=target, factory=factory, timeout=_BOUNDS["make"], env=env)
        self.step_bound = step_timeout + _KILL_AFTER_S

    def _receive(self, call: str, timeout: float) -> tuple[str, Any, list[Finding]]:
        return super()._receive(
            call, self.step_bound if call == "step" else _BOUNDS.get(call, timeout)
        )


@dataclass(slots=True)
class _Episode:
    index: int
    faulty: bool | None = None
    reset_ok: bool = False
    steps: int = 0
    incomplete: int = 0
    max_step_s: float = 0.0
    error: BaseException | None = None
    began: float = 0.0
    seconds: float = 0.0
    injected: int | None = None
    """Messages its faults touched, as the relay said at the next reset (``None``: unknown)."""


class _Watch(Callback):
    """Times every step, records each episode's probe and outcome, finds TO-1 and ROS-6."""

    def __init__(self, log: FindingLog, bound: float) -> None:
        self.log = log
        self.bound = bound
        self.episodes: dict[int, _Episode] = {}
        self.not_ros = False
        self._started: float | None = None
        self._control: Any = None

    def _find(self, finding: Finding) -> None:
        self.log.report([finding])

    def on_train_start(self, data: Any) -> None:
        self._control = data.control

    def on_episode_start(self, data: Any) -> None:
        self.episodes[data.episode] = _Episode(data.episode, began=Clock.now())

    def on_episode_end(self, data: Any) -> None:
        record = self.episodes.get(data.episode)
        if record is not None:
            record.seconds = Clock.now() - record.began

    def on_reset(self, data: Any) -> None:
        episode = self.episodes[data.episode]
        episode.reset_ok = True
        probe = data.extras.get(FaultProbe)
        if probe is None:
            self.not_ros = True
            self._control.request_stop("not a ROS 2 connector env")
            return
        episode.faulty = probe.faulty
        before = self.episodes.get(data.episode - 1)
        if probe.injected is not None and before is not None and before.faulty:
            before.injected = probe.injected
        if probe.leftovers:
            self._find(
                Finding(
                    "ROS-6",
                    f"at reset {probe.reset} of the env's process, still running from earlier "
                    f"envs: {', '.join(probe.leftovers)}; close() and every timeout must stop "
                    "what the connector started (join its threads, destroy its nodes)",
                    episode=data.episode,
                )
            )

    def before_step(self, data: Any) -> None:
        self._started = Clock.now()

    def _timed(self, episode: int, step: int) -> None:
        if self._started is None:
            return
        took, self._started = Clock.now() - self._started, None
        record = self.episodes[episode]
        record.max_step_s = max(record.max_step_s, took)
        if took > self.bound:
            self._find(
                Finding(
                    "TO-1",
                    f"a step took {took:.2f} s, more than the connector's step_timeout + "
                    f"{SLACK_S:g} s ({self.bound:g} s): every step must return or raise "
                    "StepTimeout within its bound, whatever the graph does",
                    episode=episode,
                    step=step,
                )
            )

    def after_step(self, data: Any) -> None:
        self._timed(data.episode, data.step)
        self.episodes[data.episode].steps += 1

    def on_exception(self, data: Any) -> None:
        record = self.episodes.get(data.origin_episode)
        if record is None:
            return
        if data.origin_step is not None:
            record.incomplete += 1
            self._timed(data.origin_episode, data.origin_step)
        record.error = data.error


def _classify(error: BaseException, result: CellResult, episode: int) -> list[Finding]:
    """Count an exception in the matrix; the findings it stands for."""
    if isinstance(error, StepTimeout):  # the checker killed the call: it did not end in time
        result.hangs += 1
        return [
            Finding(
                "TO-1",
                f"{error}: the connector neither returned nor raised its StepTimeout; the "
                "checker killed it",
                episode=episode,
            )
        ]
    if isinstance(error, RemoteError) and error.type_name == "CommitTimeout":
        result.timeouts += 1
        return []
    if isinstance(error, ContractViolation):
        if error.findings and all(f.clause == "ROS-2" for f in error.findings):
            result.refusals += 1
            return []
        return [f if f.episode is not None else replace(f, episode=episode) for f in error.findings]
    return [
        Finding(
            "EXC-1",
            f"the env raised under faults: {one_line(str(error))}; a connector ends a call it "
            "cannot complete with StepTimeout",
            episode=episode,
        )
    ]


def _run(
    host: _FaultHost, cells: Sequence[FaultCell], seed: int, step_timeout: float
) -> tuple[list[CellResult], list[list[Finding]], bool]:
    """Run every cell (a faulty episode, then one without faults) in one trainer run: each
    cell's result and findings, and whether the env offered no fault probe (not a connector)."""
    results = [CellResult(cell) for cell in cells]
    log = FindingLog(Mode.COLLECT)
    watch = _Watch(log, step_timeout + SLACK_S)
    ros = RosValidator(log, Mode.COLLECT)
    trainer = Trainer(
        host.make,
        RandomAgent(seed),
        [ros, watch],
        validation="collect",
        recoverable=(StepTimeout, EnvCrashed, RemoteError, ContractViolation),
    )
    try:
        summary = trainer.run(episodes=2 * len(cells), seed=seed, raise_on_failure=False)
    finally:
        trainer.close()
    raise_interrupt(summary)
    found: list[list[Finding]] = [[] for _ in cells]
    if not watch.not_ros:
        found[-1] += _after_close(host, seed + 2 * len(cells))

    def cell_of(episode: int | None) -> int:
        return min(max(0, (episode or 0) // 2), len(cells) - 1)

    for f in (*trainer.findings.findings, *log.findings):
        found[cell_of(f.episode)].append(f)
    for info in summary.exceptions:
        k = cell_of(info.origin_episode)
        found[k] += _classify(info.error, results[k], info.origin_episode or 0)
    for k, result in enumerate(results):
        episodes = [e for i, e in watch.episodes.items() if cell_of(i) == k]
        result.steps = sum(e.steps for e in episodes)
        result.incomplete = sum(e.incomplete for e in episodes)
        result.max_step_s = max((e.max_step_s for e in episodes), default=0.0)
        counted = [e.injected for e in episodes if e.faulty and e.injected is not None]
        result.injected = sum(counted) if counted else None
        found[k] += _recovery(watch.episodes.get(2 * k + 1), found[k])
        for f in found[k]:
            if f.level is Level.MUST:
                result.violations[f.clause] = result.violations.get(f.clause, 0) + 1
        result.recovered = not any(f.clause == "ROS-7" for f in found[k])
        result.seconds = sum(e.seconds for e in episodes)
    named = [
        [replace(f, message=f"under {cells[k].label}: {f.message}") for f in cell_found]
        for k, cell_found in enumerate(found)
    ]
    return results, named, watch.not_ros


def _after_close(host: _FaultHost, seed: int) -> list[Finding]:
    """ROS-6 after the last env's ``close()``: build one more instance in the env's process
    (the previous one is closed first) and read the leftovers its first reset reports."""
    try:
        adapter = host.make()
        try:
            outcome = adapter.reset(seed, None)
        finally:
            adapter.close()
    except (StepTimeout, EnvCrashed, RemoteError, ContractViolation, LoadError) as err:
        # the cells' runs built one instance: this may be the first build after a close
        return call_findings(err, "building and resetting an instance after close(), for ROS-6")
    probe = outcome.extras.get(FaultProbe)
    if probe is None or not probe.leftovers:
        return []
    return [
        Finding(
            "ROS-6",
            f"after close(), still running in the env's process: {', '.join(probe.leftovers)}; "
            "close() must stop what the connector started (join its threads, destroy its "
            "nodes, stop its processes)",
        )
    ]


def _recovery(after: _Episode | None, found: Sequence[Finding]) -> list[Finding]:
    """ROS-7: the episode after the cell's faults must be clean."""
    if after is None:
        return [Finding("ROS-7", "no episode began after the faults stopped (the run ended)")]
    why = []
    if after.faulty is not False or not after.reset_ok:
        why.append("its reset failed")
    if after.error is not None:
        why.append(f"it raised {type(after.error).__name__}: {one_line(str(after.error))}")
    if after.steps == 0:
        why.append("it completed no step")
    clauses = sorted({f.clause for f in found if f.episode == after.index and f.clause != "ROS-7"})
    if clauses:
        why.append(f"it has findings of {', '.join(clauses)}")
    if not why:
        return []
    return [
        Finding(
            "ROS-7",
            f"the first episode after the faults stopped (episode {after.index}) was not clean: "
            f"{'; '.join(why)}",
            episode=after.index,
        )
    ]


_MOST_PLAN = 120_000
"""Bytes of a fault plan's JSON that may go to the checking child (Linux takes at most 128 KiB
in one environment string; 700 rules, about 25 kB of TOML, failed there as a LoadError that
named a bound method)."""


def check_faults(
    target: str | Callable[[], Any],
    profile: str = "quick",
    *,
    seed: int = 0,
    step_timeout: float = STEP_TIMEOUT,
    kinds: Sequence[str] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Certify a ROS 2 connector env under the faults of ``profile``.

    Args:
        target: an env target whose factory returns a :class:`~marlspec.ros.Ros2ParallelEnv`
            (its sim started), or such a picklable factory.
        profile: ``"quick"``, ``"full"``, the path of a schedule file (one cell), or
            ``"search"``: Hypothesis draws schedules and shrinks the first failing one
            (:mod:`.fault_search`).
        seed: the schedules' seed and the run seed.
        step_timeout: the connector's ``step_timeout`` during the check, s.
        kinds: run only the cells of these fault kinds (``None``: all of the profile's).
        progress: called with a short status line before each cell.

    Returns:
        The report: a row per clause and per cell, ``meta["fault_matrix"]`` the matrix, and a
        :class:`~.fault_matrix.FaultReproducer` (the cell's schedule) per failing clause.

    Raises:
        LoadError: a bad profile, a target that cannot be loaded or built, or one that is not
            a ROS 2 connector env.
    """
    if profile == "search":
        from .fault_search import search_faults

        return search_faults(target, seed=seed, step_timeout=step_timeout, progress=progress)
    try:
        cells = cells_for(profile, seed)
    except ValueError as err:
        raise LoadError(str(err)) from None
    if kinds is not None:
        cells = tuple(c for c in cells if c.kind in kinds)
    if not cells:
        raise LoadError(f"--faults {profile}: no cell of the kinds {', '.join(kinds or ())}")
    return check_cells(
        target, cells, seed=seed, step_timeout=step_timeout, profile=profile, progress=progress
    )


def check_cells(
    target: str | Callable[[], Any],
    cells: Sequence[FaultCell],
    *,
    seed: int = 0,
    step_timeout: float = STEP_TIMEOUT,
    profile: str = "",
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Certify a ROS 2 connector env under ``cells`` (in one env process); see
    :func:`check_faults`.

    Raises:
        LoadError: a target that cannot be loaded or built, or one that is not a ROS 2
            connector env; or no cell was exercised and nothing was found (every fault fired
            after the steps, or never): a report would pass having checked nothing.
    """
    name = target if isinstance(target, str) else factory_name(target)
    note = progress or (lambda _msg: None)
    plan = FaultPlan(tuple(c.schedule for c in cells), seed=seed, step_timeout=step_timeout)
    env = {PLAN_VAR: plan.to_json()}
    if len(env[PLAN_VAR].encode()) > _MOST_PLAN:  # past it, starting the child fails (E2BIG)
        rules = sum(len(c.schedule.rule) for c in cells)
        raise LoadError(
            f"{name}: the fault plan ({rules} rules) is {len(env[PLAN_VAR].encode())} bytes, "
            f"more than the {_MOST_PLAN} an environment variable carries to the checking child: "
            'give fewer rules (a pattern such as topic = "/robot_*" covers many topics)'
        )
    if isinstance(target, str):
        host = _FaultHost(target, None, step_timeout, env)
    else:
        host = _FaultHost(None, target, step_timeout, env)
    started = Clock.now()
    note(f"faults: {len(cells)} cells ({', '.join(c.label for c in cells)})")
    with host:
        results, per_cell, not_ros = _run(host, cells, seed, step_timeout)
    if not_ros:
        raise LoadError(
            f"{name}: --faults needs a ROS 2 connector env (a factory returning "
            "marlspec.ros.Ros2ParallelEnv); this env is not one"
        )
    if not any(per_cell) and not any(r.exercised for r in results):
        what = f"--faults {profile}" if profile else "the fault cells"
        raise LoadError(
            f"{name}: {what}: no fault fired where a step met it, in any cell "
            f"({'; '.join(r.summary().rpartition('; not exercised: ')[2] for r in results)}): "
            "nothing was checked under faults, so there is no verdict (a pass would certify "
            "nothing)"
        )
    findings: list[Finding] = []
    reproducers: dict[str, FaultReproducer] = {}
    for cell, found in zip(cells, per_cell, strict=True):
        findings += found
        for f in found:
            if f.level is Level.MUST:
                reproducers.setdefault(
                    f.clause, FaultReproducer(name, cell.schedule, f.clause, cell.label)
                )
    rows = _clause_rows(findings) + cell_checks(results)
    return Report(
        name,
        (),
        rows,
        meta={
            "faults": {"profile": profile, "step_timeout": step_timeout, "slack_s": SLACK_S},
            "fault_matrix": [r.to_json() for r in results],
            "seconds": round(Clock.now() - started, 2),
        },
        reproducers=reproducers,
        groups=group_findings(findings),
    )


def _clause_rows(findings: Sequence[Finding]) -> tuple[CheckResult, ...]:
    failed = {f.clause for f in findings if f.level is Level.MUST}
    return tuple(
        CheckResult(
            cid, CheckStatus.FAIL if cid in failed else CheckStatus.PASS, CLAUSES[cid].title
        )
        for cid in FAULT_CLAUSES
    )
