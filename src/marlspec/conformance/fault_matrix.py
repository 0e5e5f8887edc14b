"""The fault profiles of ``marlspec check --faults`` and the matrix they report (no ROS).

A profile is a list of :class:`FaultCell` (a fault kind at an intensity, as one seeded
:class:`~marlspec.ros.schedule.FaultSchedule`); each cell's run gives a :class:`CellResult`.
The report's matrix rows, its JSON ``fault_matrix`` and its JUnit test cases are all made from
the same :class:`CellResult` objects (:func:`cell_checks`, :meth:`CellResult.to_json`), so they
cannot disagree.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from marlspec.ros.schedule import Burst, FaultRule, FaultSchedule, Partition, Stall, load_schedule

from .report import CELL_ROW, CheckResult, CheckStatus

__all__ = [
    "FAULT_KINDS",
    "FAULT_PROFILES",
    "CellResult",
    "FaultCell",
    "FaultReproducer",
    "cell_checks",
    "cell_schedule",
    "cells_for",
    "rule_for",
    "schedule_toml",
]

WINDOW_AT = 20
"""The message (per topic, counted from the episode's first command: the cells' schedules have
``windows_from = "command"``) at which a stall, a partition or a crash begins: about 1 s into
the steps on a 20 Hz graph, a third of the way through a 60-step episode. Counted from the
relay's start, as it once was (message 60), the window moved with the reset: on busy cores a
slow reset took all 60 messages, the stall fell inside it, no step met it, and the cell passed a
connector whose step bound is broken (``marlspec.ros.mutants:newest_env``)."""

FAULT_KINDS: tuple[str, ...] = (
    "none",
    "delay",
    "drop",
    "burst",
    "duplicate",
    "reorder",
    "stall",
    "partition",
    "backwards",
    "crash",
)
"""What a cell can inject; ``none`` is the baseline."""

_QUICK: tuple[tuple[str, float], ...] = (
    ("delay", 0.1),
    ("drop", 0.3),
    ("duplicate", 0.5),
    ("stall", 2.5),
    ("crash", WINDOW_AT),
)
_FULL: tuple[tuple[str, float], ...] = (
    ("none", 0.0),
    ("delay", 0.05),
    ("delay", 0.2),
    ("drop", 0.1),
    ("drop", 0.5),
    ("burst", 0.05),
    ("burst", 0.3),
    ("duplicate", 0.2),
    ("duplicate", 0.8),
    ("reorder", 0.1),
    ("reorder", 0.4),
    ("stall", 1.5),
    ("stall", 3.0),
    ("partition", 1.5),
    ("partition", 3.0),
    ("backwards", 0.05),
    ("backwards", 0.3),
    ("crash", WINDOW_AT),
    ("crash", 2 * WINDOW_AT),
)
FAULT_PROFILES: Mapping[str, tuple[tuple[str, float], ...]] = {"quick": _QUICK, "full": _FULL}
"""Each profile's cells as (kind, intensity). Intensities: delay in s (jitter half of it), drop,
duplicate, reorder and backwards as probabilities per message, burst as the good-to-bad
probability of a Gilbert-Elliott chain (bad_to_good 0.3), stall and partition in s, crash as the
message number at which the relay exits."""


def rule_for(kind: str, intensity: float) -> FaultRule | None:
    """The rule of one cell (``None`` for ``none``); it matches every relayed topic.

    Raises:
        ValueError: for an unknown kind or an intensity out of range.
    """
    rules: dict[str, Any] = {
        "none": lambda: None,
        "delay": lambda: FaultRule(delay=intensity, jitter=intensity / 2),
        "drop": lambda: FaultRule(drop=intensity),
        "burst": lambda: FaultRule(burst=Burst(good_to_bad=intensity, bad_to_good=0.3)),
        "duplicate": lambda: FaultRule(duplicate=intensity),
        "reorder": lambda: FaultRule(reorder=intensity, reorder_window=2, reorder_hold=0.5),
        "stall": lambda: FaultRule(stall=Stall(at=WINDOW_AT, duration=intensity)),
        "partition": lambda: FaultRule(partition=Partition(at=WINDOW_AT, duration=intensity)),
        "backwards": lambda: FaultRule(backwards=intensity, backwards_by=1.0),
        "crash": lambda: FaultRule(crash_at=int(intensity)),
    }
    if kind not in rules:
        raise ValueError(f"unknown fault kind {kind!r}; one of {', '.join(FAULT_KINDS)}")
    made: FaultRule | None = rules[kind]()
    return made


@dataclass(frozen=True, slots=True)
class FaultCell:
    """One fault kind at one intensity (or a schedule file), as a schedule."""

    kind: str
    intensity: float
    schedule: FaultSchedule

    @property
    def label(self) -> str:
        """``stall=2.5`` (``schedule=FILE`` for a file)."""
        return f"{self.kind}={self.intensity:g}" if self.kind != "schedule" else self.kind


def cell_schedule(seed: int, rules: tuple[FaultRule, ...]) -> FaultSchedule:
    """A cell's schedule: ``rules`` with their windows counted from the first command."""
    return FaultSchedule(seed=seed, rule=rules, windows_from="command")


def cells_for(profile: str, seed: int) -> tuple[FaultCell, ...]:
    """The cells of a profile name or a schedule file.

    Raises:
        ValueError: for a name that is neither a profile nor a readable schedule file (naming
            it), or a schedule file with a bad value.
    """
    if profile in FAULT_PROFILES:
        cells = []
        for kind, intensity in FAULT_PROFILES[profile]:
            rule = rule_for(kind, intensity)
            rules = () if rule is None else (rule,)
            cells.append(FaultCell(kind, intensity, cell_schedule(seed, rules)))
        return tuple(cells)
    path = Path(profile)
    if not path.is_file():
        raise ValueError(
            f"--faults {profile}: not a profile ({', '.join(FAULT_PROFILES)}, search) nor a "
            "schedule file"
        )
    import tomllib

    try:
        schedule = load_schedule(path)
    except (OSError, tomllib.TOMLDecodeError, ValueError) as err:
        raise ValueError(f"--faults {profile}: {err}") from None
    return (FaultCell("schedule", 0.0, schedule),)


@dataclass(slots=True)
class CellResult:
    """What one cell's run gave (one row of the matrix).

    Attributes:
        steps: complete steps (transitions built).
        timeouts: calls the connector ended in time with its own timeout (``CommitTimeout``).
        hangs: calls the checker had to kill (no answer within its bound).
        refusals: messages the connector refused (ROS-2: a commit going back), ending a step.
        incomplete: steps begun that built no transition.
        recovered: the first episode after the faults was clean (ROS-7).
        max_step_s: the slowest step call, returned or raised, s.
        violations: the cell's failing findings, by clause.
        seconds: the cell's wall time.
        injected: messages the cell's faults touched, as the relay counted them (``None``:
            unknown, such as after the env was rebuilt mid-episode, or a relay killed before it
            said its final count). A cell whose faults never fired (0: its episode ended before
            a window fault's start) certifies nothing: it is reported not exercised, never
            passed; so is one whose count is unknown unless a step shows a fault's effect (a
            timeout, a hang, a refusal, an incomplete step). So is a cell whose only faults are
            crashes (the ``crash`` cells; a schedule file of ``crash_at`` rules) when no crash
            ended a step: after the relay is gone no observation can arrive, so a crash that met
            a step leaves a timeout, a hang, a refusal, an incomplete step or a finding; with
            none of them it came after the episode's last step (the relay counts it all the
            same).
            The ``none`` baseline has nothing to fire and is exercised by running.
    """

    cell: FaultCell
    steps: int = 0
    timeouts: int = 0
    hangs: int = 0
    refusals: int = 0
    incomplete: int = 0
    recovered: bool = False
    max_step_s: float = 0.0
    violations: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    injected: int | None = None

    @property
    def passed(self) -> bool:
        """Whether the cell has no failing finding."""
        return not self.violations

    @property
    def exercised(self) -> bool:
        """Whether the cell's faults fired where a step met them (the relay's count says so, or,
        when it is unknown, a step shows their effect); the ``none`` baseline always."""
        if self.cell.kind == "none":
            return True
        if self.injected == 0:
            return False
        if self.injected is None:  # no count: only what the steps show is evidence
            return self._crash_met_a_step()
        return not _crash_only(self.cell.schedule) or self._crash_met_a_step()

    def _crash_met_a_step(self) -> bool:
        return bool(
            self.timeouts or self.hangs or self.refusals or self.incomplete or self.violations
        )

    @property
    def status(self) -> CheckStatus:
        """Its check row's status: fail, pass, or skip (no failing finding, but no fault fired:
        not exercised)."""
        if not self.passed:
            return CheckStatus.FAIL
        return CheckStatus.PASS if self.exercised else CheckStatus.SKIP

    def summary(self) -> str:
        """One line: the row's figures."""
        failed = ", ".join(f"{c} x{n}" for c, n in sorted(self.violations.items())) or "none"
        return (
            f"steps {self.steps}, timeouts {self.timeouts}, hangs {self.hangs}, refusals "
            f"{self.refusals}, incomplete {self.incomplete}, recovered "
            f"{'yes' if self.recovered else 'no'}, max step {self.max_step_s:.3f} s; "
            f"violations: {failed}"
            + (
                ""
                if self.exercised
                else "; not exercised: "
                + (
                    "the relay did not say how many messages its faults touched, and no step "
                    "showed them (no timeout, hang, refusal or incomplete step)"
                    if self.injected is None
                    else (
                        "its crash ended no step (it came after the episode's last step"
                        if self.injected
                        else "none of its faults fired (the episode ended before them"
                    )
                    + ": lengthen episodes or start the faults earlier)"
                )
            )
        )

    def to_json(self) -> dict[str, Any]:
        """The row in the JSON report's ``fault_matrix``."""
        return {
            "fault": self.cell.kind,
            "intensity": self.cell.intensity,
            "label": self.cell.label,
            "steps": self.steps,
            "timeouts": self.timeouts,
            "hangs": self.hangs,
            "refusals": self.refusals,
            "incomplete": self.incomplete,
            "recovered": self.recovered,
            "max_step_s": round(self.max_step_s, 4),
            "violations": dict(sorted(self.violations.items())),
            "injected": self.injected,
            "exercised": self.exercised,
            "status": self.status.value,
            "seconds": round(self.seconds, 2),
        }


def _crash_only(schedule: FaultSchedule) -> bool:
    """Whether ``schedule``'s only faults are crashes (a profile's ``crash`` cell, or a
    schedule file of ``crash_at`` rules alone)."""
    rules = schedule.rule
    return bool(rules) and all(
        r.crash_at is not None and replace(r, crash_at=None, topic="*", start=0) == FaultRule()
        for r in rules
    )


def cell_checks(results: Sequence[CellResult]) -> tuple[CheckResult, ...]:
    """One check row per cell (``faults stall=2.5``): failing exactly when the cell has a
    failing finding, which also fails that finding's clause row; skipped (not exercised) when
    none of its faults fired."""
    return tuple(
        CheckResult(
            f"{CELL_ROW}{r.cell.label}",
            r.status,
            r.summary(),
        )
        for r in results
    )


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    return repr(value)


def schedule_toml(schedule: FaultSchedule, comment: str = "") -> str:
    """``schedule`` as a schedule file (``marlspec check TARGET --faults FILE`` replays it);
    fields at their default are left out."""
    default = asdict(FaultRule())
    lines = [f"# {line}" for line in comment.splitlines()]
    lines.append(f"seed = {schedule.seed}")
    if schedule.windows_from != FaultSchedule().windows_from:
        lines.append(f"windows_from = {_toml_value(schedule.windows_from)}")
    for rule in schedule.rule:
        lines += ["", "[[rule]]"]
        for key, value in asdict(rule).items():
            if value is not None and (key == "topic" or value != default[key]):
                lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True, slots=True)
class FaultReproducer:
    """The schedule of a failing cell: save it, replay it with ``--faults FILE``."""

    target: str
    schedule: FaultSchedule
    clause: str
    label: str

    @property
    def seed(self) -> int:
        """The schedule's seed."""
        return self.schedule.seed

    @property
    def steps(self) -> int:
        """Rules in the schedule (its size)."""
        return len(self.schedule.rule)

    def to_json(self) -> dict[str, Any]:
        """The reproducer in the JSON report."""
        return {
            "kind": "fault_schedule",
            "target": self.target,
            "clause": self.clause,
            "cell": self.label,
            "schedule": asdict(self.schedule),
            "replay": f"marlspec check {self.target} --faults SCHEDULE.toml",
        }

    def snippet(self) -> str:
        """The schedule file, and how to replay it."""
        return schedule_toml(
            self.schedule,
            f"{self.clause} under {self.label}: save as SCHEDULE.toml, then\n"
            f"marlspec check {self.target} --faults SCHEDULE.toml",
        )
