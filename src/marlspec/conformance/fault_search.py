"""``--faults search``: Hypothesis draws fault schedules and shrinks the first failing one.

A drawn :class:`~marlspec.ros.schedule.FaultSchedule` has one to three rules, each of one fault
kind at an intensity Hypothesis can shrink (towards fewer rules, a kind earlier in
:data:`SEARCH_KINDS`, a smaller intensity). Each example is one cell run by
:func:`~.faults.check_cells` (a faulty episode, then the one after it) in a fresh env process;
the first failing schedule is shrunk, within a budget of runs, to the smallest one that still
fails, and the report is that schedule's run, its reproducer the schedule itself (saved with
``--save-repro``, replayed with ``--faults FILE``). The relay's decisions are keyed by (seed,
topic, message number), so a schedule fails again the same way when replayed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from marlspec.ros.schedule import FaultRule, FaultSchedule

from .fault_matrix import FaultCell, cell_schedule, rule_for
from .interrupts import CallerInterrupt, carried
from .report import Report

if TYPE_CHECKING:
    from hypothesis.strategies import SearchStrategy

__all__ = ["SEARCH_KINDS", "SearchBudget", "schedules", "search_faults", "shrink_schedule"]

SEARCH_KINDS: tuple[str, ...] = (
    "duplicate",
    "drop",
    "delay",
    "stall",
    "crash",
    "burst",
    "partition",
    "reorder",
    "backwards",
)
"""The kinds a drawn rule may have, simplest first (Hypothesis shrinks towards the first)."""

_LEVELS: dict[str, tuple[float, ...]] = {
    "duplicate": (0.1, 0.3, 0.5, 0.9),
    "drop": (0.1, 0.3, 0.6),
    "delay": (0.02, 0.1, 0.3),
    "stall": (0.5, 1.5, 2.5, 4.0),
    "crash": (40, 20, 10, 3),
    "burst": (0.02, 0.1, 0.3),
    "partition": (0.5, 1.5, 3.0),
    "reorder": (0.1, 0.3, 0.6),
    "backwards": (0.05, 0.2, 0.5),
}
"""Each kind's intensities, mildest first."""


def schedules(seed: int) -> SearchStrategy[FaultSchedule]:
    """Fault schedules of one to three rules with ``seed`` (shrinking: fewer rules, simpler
    kinds, milder intensities)."""
    from hypothesis import strategies as st

    def rule(kind: str) -> SearchStrategy[FaultRule]:
        def made(level: float) -> FaultRule:
            built = rule_for(kind, level)
            return built if built is not None else FaultRule()

        return st.sampled_from(_LEVELS[kind]).map(made)

    rules = st.sampled_from(SEARCH_KINDS).flatmap(rule)
    return st.lists(rules, min_size=1, max_size=3).map(lambda r: cell_schedule(seed, tuple(r)))


@dataclass(slots=True)
class SearchBudget:
    """How many runs the search may make.

    Attributes:
        examples: schedules drawn before the first failure (at most).
        shrink_runs: runs after the first failure, to shrink it.
    """

    examples: int = 6
    shrink_runs: int = 6
    runs: int = 0
    failed_at: int | None = None
    verdicts: dict[FaultSchedule, bool] = field(default_factory=dict)
    """Whether each schedule run failed (a schedule drawn twice runs once)."""
    reports: dict[FaultSchedule, Report] = field(default_factory=dict)

    def spent(self) -> bool:
        """Whether shrinking may make no more runs."""
        return self.failed_at is not None and self.runs - self.failed_at >= self.shrink_runs


def shrink_schedule(
    fails: Callable[[FaultSchedule], bool], seed: int, budget: SearchBudget
) -> FaultSchedule | None:
    """The smallest drawn schedule for which ``fails`` holds, within ``budget`` (``None``: no
    drawn schedule failed). ``fails`` is called once per schedule; once the budget is spent,
    the schedules Hypothesis still proposes count as not failing, so the smallest failure seen
    is kept."""
    from hypothesis import HealthCheck, Phase, find, settings
    from hypothesis.errors import NoSuchExample, StopTest

    def condition(schedule: FaultSchedule) -> bool:
        known = budget.verdicts.get(schedule)
        if known is not None:  # two draws, one schedule: no second run
            return known
        if budget.spent():
            return False
        if budget.failed_at is None and budget.runs >= budget.examples:
            return False
        budget.runs += 1
        # the caller's interrupt past Hypothesis (it would replay it and find it flaky)
        failed = budget.verdicts[schedule] = carried(fails, schedule, passing=(StopTest,))
        if failed and budget.failed_at is None:
            budget.failed_at = budget.runs
        return failed

    try:
        found: FaultSchedule = find(
            schedules(seed),
            condition,
            settings=settings(
                max_examples=budget.examples,
                database=None,
                derandomize=True,
                deadline=None,
                phases=(Phase.generate, Phase.shrink),
                suppress_health_check=list(HealthCheck),
            ),
        )
    except NoSuchExample:
        return None
    except CallerInterrupt as interrupted:
        raise interrupted.error from None
    return found


def search_faults(
    target: str | Callable[[], Any],
    *,
    seed: int = 0,
    step_timeout: float = 1.0,
    budget: SearchBudget | None = None,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Draw schedules until one fails ``target``, shrink it, and report its run.

    Returns:
        The smallest failing schedule's report (``meta["search"]`` says what the search did),
        or, when none failed, the report of the last schedule drawn.

    Raises:
        LoadError: as :func:`~.faults.check_cells`.
    """
    from .faults import check_cells

    spent = budget if budget is not None else SearchBudget()
    note = progress or (lambda _msg: None)
    last: list[Report] = []

    def fails(schedule: FaultSchedule) -> bool:
        cell = FaultCell("schedule", 0.0, schedule)
        note(f"faults search: run {spent.runs} ({len(schedule.rule)} rule(s))")
        report = check_cells(target, [cell], seed=seed, step_timeout=step_timeout)
        spent.reports[schedule] = report
        last[:] = [report]
        return not report.passed

    minimal = shrink_schedule(fails, seed, spent)
    chosen = spent.reports[minimal] if minimal is not None else (last[0] if last else None)
    if chosen is None:
        raise RuntimeError("the fault search made no run")  # examples >= 1 always runs one
    meta = dict(chosen.meta)
    meta["faults"] = {**meta.get("faults", {}), "profile": "search"}
    meta["search"] = {
        "runs": spent.runs,
        "examples": spent.examples,
        "shrink_runs": spent.shrink_runs,
        "failed_at_run": spent.failed_at,
        "minimal_rules": len(minimal.rule) if minimal is not None else None,
    }
    return Report(
        chosen.target,
        (),
        chosen.checks,
        strict=chosen.strict,
        meta=meta,
        reproducers=chosen.reproducers,
        groups=chosen.groups,
    )
