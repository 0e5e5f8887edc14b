"""The fault profiles and matrix of ``marlspec check --faults`` (no ROS): schedules round-trip
through their file form, the plan through its JSON, and the matrix rows, JSON and JUnit agree."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from marlspec.checks.findings import Finding
from marlspec.conformance.fault_matrix import (
    FAULT_PROFILES,
    CellResult,
    FaultCell,
    cell_checks,
    cells_for,
    schedule_toml,
)
from marlspec.conformance.junit import to_junit
from marlspec.conformance.render import verdict_word
from marlspec.conformance.report import CheckResult, CheckStatus, Report, group_findings
from marlspec.ros.injection import FaultPlan
from marlspec.ros.schedule import FaultRule, FaultSchedule, load_schedule


@pytest.mark.parametrize("profile", sorted(FAULT_PROFILES))
def test_every_cell_schedule_round_trips_through_its_schedule_file(profile, tmp_path):
    for cell in cells_for(profile, seed=5):
        path = tmp_path / f"{cell.kind}.toml"
        path.write_text(schedule_toml(cell.schedule, f"cell {cell.label}"), encoding="utf-8")
        assert load_schedule(path) == cell.schedule


def test_a_schedule_file_is_a_one_cell_profile(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('seed = 3\n[[rule]]\ntopic = "*"\nduplicate = 0.5\n', encoding="utf-8")
    (cell,) = cells_for(str(path), seed=0)
    assert cell.kind == "schedule"
    assert cell.schedule.seed == 3
    assert cell.schedule.rule[0].duplicate == 0.5


@pytest.mark.parametrize("text", ["slow", "", "quick,full"])
def test_a_name_that_is_no_profile_and_no_file_is_refused(text):
    with pytest.raises(ValueError, match="not a profile"):
        cells_for(text, seed=0)


def test_a_bad_schedule_file_is_refused_naming_it(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[[rule]]\ndrop = 2.0\n", encoding="utf-8")
    with pytest.raises(ValueError, match="drop"):
        cells_for(str(path), seed=0)


def test_the_plan_round_trips_and_alternates_faulty_and_recovery_episodes():
    cells = cells_for("quick", seed=9)
    plan = FaultPlan(tuple(c.schedule for c in cells), seed=9, step_timeout=1.0)
    again = FaultPlan.from_json(plan.to_json())
    assert again == plan
    assert [plan.cell_of(e) for e in range(2 * len(cells) + 2)] == [
        *(x for k in range(len(cells)) for x in (k, None)),
        None,
        None,
    ]


def _report(results: list[CellResult], findings: list[Finding]) -> Report:
    return Report(
        "t",
        (),
        cell_checks(results),
        meta={"fault_matrix": [r.to_json() for r in results]},
        groups=group_findings(findings),
    )


def test_matrix_rows_json_and_junit_agree_with_the_verdict():
    cells = cells_for("quick", seed=0)
    ok = CellResult(cells[0], steps=10, recovered=True)
    bad = CellResult(cells[3], steps=4, timeouts=1, violations={"ROS-1": 2})
    finding = Finding("ROS-1", "under stall=2.5: stale", episode=6)
    passing = _report([ok], [])
    failing = _report([ok, bad], [finding])
    for report, failures in ((passing, 0), (failing, 2)):  # the cell's row and its clause's
        data = report.to_json()
        assert data["verdict"] == report.verdict
        statuses = {c["name"]: c["status"] for c in data["checks"]}
        for row in data["fault_matrix"]:
            assert statuses[f"faults {row['label']}"] == row["status"]
        root = ET.fromstring(to_junit(report))
        assert int(root.get("failures") or -1) == failures
    assert passing.passed
    assert not failing.passed


def test_a_cell_whose_faults_never_fired_is_skipped_not_passed():
    cells = cells_for("quick", seed=0)
    idle = CellResult(cells[3], steps=40, recovered=True, injected=0)
    fired = CellResult(cells[0], steps=40, recovered=True, injected=12)
    report = _report([idle, fired], [])
    statuses = [c.status for c in report.checks]
    assert statuses == [CheckStatus.SKIP, CheckStatus.PASS]
    assert verdict_word(report) == "PASS (1 fault cell not exercised)"
    rows = report.to_json()["fault_matrix"]
    assert [r["exercised"] for r in rows] == [False, True]
    assert "not exercised" in report.checks[0].detail
    # a skipped clause row is counted apart from the cells
    rows = (CheckResult("ROS-3", CheckStatus.SKIP, "not reached"), *report.checks)
    both = Report("t", (), rows, meta=report.meta)
    assert verdict_word(both) == "PASS (1 clause and 1 fault cell not exercised)"
    failing = CellResult(cells[3], steps=4, injected=0, violations={"ROS-1": 1})
    assert failing.status is CheckStatus.FAIL  # a failure counts whether or not faults fired


def test_a_cell_whose_count_is_unknown_is_exercised_only_by_what_its_steps_show():
    # the relay did not say its final count (killed after its SIGTERM grace) and no step read
    # one: "nothing says they did not fire" passed the cell with no evidence that its faults
    # met a step
    cell = cells_for("quick", seed=0)[1]
    unknown = CellResult(cell, steps=40, recovered=True)
    assert (unknown.exercised, unknown.status) == (False, CheckStatus.SKIP)
    assert "the relay did not say how many messages its faults touched" in unknown.summary()
    assert verdict_word(_report([unknown], [])) == "PASS (1 fault cell not exercised)"
    for shown in (
        CellResult(cell, steps=40, timeouts=1, recovered=True),
        CellResult(cell, steps=40, refusals=2, recovered=True),
        CellResult(cell, steps=40, incomplete=1, recovered=True),
    ):
        assert (shown.exercised, shown.status) == (True, CheckStatus.PASS)
    assert CellResult(cell, steps=40, violations={"ROS-1": 1}).status is CheckStatus.FAIL


def test_the_baseline_cell_is_exercised_by_running_it():
    # the full profile's `none` cell has no fault to fire: it read "PASS (1 fault cell not
    # exercised)" on a connector that passed every cell
    (baseline,) = (c for c in cells_for("full", seed=0) if c.kind == "none")
    result = CellResult(baseline, steps=120, recovered=True, injected=0)
    assert (result.exercised, result.status) == (True, CheckStatus.PASS)
    assert verdict_word(_report([result], [])) == "PASS"


def test_a_crash_that_ended_no_step_is_not_exercised():
    # a crash counted by the relay after the faulty episode's last step (full profile's
    # crash=60 on a 60-step episode, once windows counted from the first command) ended no
    # step: with no timeout, hang, refusal, incomplete step or finding it tested nothing
    crash = next(c for c in cells_for("quick", seed=0) if c.kind == "crash")
    late = CellResult(crash, steps=120, recovered=True, injected=1)
    assert (late.exercised, late.status) == (False, CheckStatus.SKIP)
    assert "its crash ended no step" in late.summary()
    assert verdict_word(_report([late], [])) == "PASS (1 fault cell not exercised)"
    for met in (
        CellResult(crash, steps=80, timeouts=1, incomplete=1, recovered=True, injected=1),
        CellResult(crash, steps=60, hangs=1, recovered=True, injected=1),
    ):
        assert (met.exercised, met.status) == (True, CheckStatus.PASS)
    stale = CellResult(crash, steps=120, injected=1, violations={"ROS-1": 3})
    assert stale.status is CheckStatus.FAIL
    # the rule is the crash's own: another kind's faults that fired are exercised as before
    fired = CellResult(cells_for("quick", seed=0)[0], steps=120, recovered=True, injected=5)
    assert fired.exercised
    # a schedule file of crashes alone is held to it; one that also drops is not
    for rules, exercised in (
        ((FaultRule(topic="/robot_*/odom", crash_at=90),), False),
        ((FaultRule(crash_at=90), FaultRule(topic="/clock", start=3, crash_at=95)), False),
        ((FaultRule(crash_at=90, drop=0.1),), True),
    ):
        cell = FaultCell("schedule", 0.0, FaultSchedule(rule=rules))
        assert CellResult(cell, steps=120, recovered=True, injected=1).exercised is exercised


def test_every_window_fault_of_the_profiles_starts_within_a_60_step_episode():
    # windows count from the episode's first command; the demo's episodes are 60 steps
    for profile in FAULT_PROFILES.values():
        for kind, intensity in profile:
            if kind == "crash":
                assert intensity < 60, (kind, intensity)


def test_a_cell_label_names_kind_and_intensity():
    assert FaultCell("stall", 2.5, cells_for("quick", 0)[3].schedule).label == "stall=2.5"


def test_the_search_shrinks_a_failing_schedule_to_its_one_guilty_rule():
    from marlspec.conformance.fault_search import SearchBudget, shrink_schedule

    calls: list[FaultSchedule] = []

    def fails(schedule: FaultSchedule) -> bool:  # the bug: duplicates at 30 % or more
        calls.append(schedule)
        return any(r.duplicate >= 0.3 or r.stall is not None for r in schedule.rule)

    budget = SearchBudget(examples=40, shrink_runs=200)
    minimal = shrink_schedule(fails, seed=2, budget=budget)
    assert minimal is not None
    assert minimal.seed == 2
    assert minimal.rule == (FaultRule(duplicate=0.3),)  # duplicate is the simplest kind
    assert len(calls) == len(set(calls)) == budget.runs  # one run per distinct schedule


def test_the_search_keeps_to_its_budget_and_keeps_the_smallest_failure_seen():
    from marlspec.conformance.fault_search import SearchBudget, shrink_schedule

    runs: list[int] = []

    def fails(schedule: FaultSchedule) -> bool:
        runs.append(1)
        return True

    budget = SearchBudget(examples=3, shrink_runs=2)
    minimal = shrink_schedule(fails, seed=0, budget=budget)
    assert minimal is not None
    assert len(runs) == budget.runs <= 1 + 2


def test_a_search_that_finds_nothing_stops_at_its_examples():
    from marlspec.conformance.fault_search import SearchBudget, shrink_schedule

    budget = SearchBudget(examples=4, shrink_runs=4)
    assert shrink_schedule(lambda _s: False, seed=0, budget=budget) is None
    assert budget.runs == 4
