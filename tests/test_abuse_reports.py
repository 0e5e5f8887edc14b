"""A report cannot be fooled: verdict, JSON checks, table, JUnit and exit code always agree.

Every violation, whatever its clause family, fails a check row of its own clause, appears in the
JSON ``checks``, the rendered table and the JUnit failures; the verdict fails exactly when the
JUnit file counts a failure and the CLI's emit path exits 1.
"""

from __future__ import annotations

import contextlib
import io
import json
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from marlspec.checks.findings import Finding
from marlspec.cli import ExitCode, _emit
from marlspec.conformance import ENV_CLAUSES
from marlspec.conformance.junit import to_junit
from marlspec.conformance.report import (
    CheckResult,
    CheckStatus,
    FindingGroups,
    Report,
    clause_checks,
    group_findings,
)
from marlspec.spec.clauses import CLAUSES, Family, Level

ALL_CLAUSES = sorted(CLAUSES)


def test_the_property_covers_every_clause_family() -> None:
    assert {CLAUSES[c].family for c in ALL_CLAUSES} == set(Family)


findings_st = st.lists(
    st.builds(
        Finding,
        st.sampled_from(ALL_CLAUSES),
        st.sampled_from(["bad value 3", "bad value 41", "other thing", ""]),
        episode=st.none() | st.integers(0, 5),
        step=st.none() | st.integers(0, 5),
        line=st.none() | st.integers(1, 99),
    ),
    max_size=12,
)
checks_st = st.lists(
    st.builds(
        CheckResult,
        st.sampled_from([*ALL_CLAUSES, "custom-check"]),
        st.sampled_from(list(CheckStatus)),
        st.text(),
    ),
    max_size=8,
)


def emitted(report: Report) -> tuple[int, dict[str, object], ET.Element, str]:
    """Run the CLI's emit path: exit code, JSON report, JUnit root, rendered table (stderr)."""
    with tempfile.TemporaryDirectory() as tmp:
        json_path, junit_path = Path(tmp) / "r.json", Path(tmp) / "j.xml"
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr):
            code = _emit(report, str(json_path), str(junit_path))
        return (
            code,
            json.loads(json_path.read_text("utf-8")),
            ET.fromstring(junit_path.read_text("utf-8")),
            stderr.getvalue(),
        )


@settings(max_examples=150)
@given(
    findings=findings_st,
    checks=checks_st,
    strict=st.booleans(),
    grouped=st.booleans(),
)
def test_verdict_json_table_junit_and_exit_code_agree(
    findings: list[Finding], checks: list[CheckResult], strict: bool, grouped: bool
) -> None:
    if grouped:
        report = Report("t", (), tuple(checks), strict=strict, groups=group_findings(findings))
    else:
        report = Report("t", tuple(findings), tuple(checks), strict=strict)
    code, data, junit, table = emitted(report)
    failures = int(junit.attrib["failures"])
    failed_cases = {f.attrib["type"] for f in junit.iter("failure")}
    failing_rows = {c["name"] for c in data["checks"] if c["status"] == "fail"}

    assert (data["verdict"] == "fail") == (failures > 0) == (code == ExitCode.VIOLATIONS)
    assert code in (ExitCode.OK, ExitCode.VIOLATIONS)
    assert failures == sum(1 for c in data["checks"] if c["status"] == "fail")
    assert failed_cases == failing_rows
    violated = {f.clause for f in findings if strict or f.level is Level.MUST}
    assert {v["clause"] for v in data["violations"]} == violated
    assert violated <= failing_rows
    assert violated <= failed_cases
    for clause_id in violated:
        assert clause_id in table
    if violated:
        assert data["verdict"] == "fail"


def test_a_ros_violation_fails_a_junit_case_of_its_own_in_an_env_report(tmp_path: Path) -> None:
    finding = Finding("ROS-2", "commit index went from 7 back to 3", episode=0, step=4)
    report = Report("ros-target", (finding,), clause_checks(ENV_CLAUSES, []))
    root = ET.fromstring(to_junit(report))
    assert root.attrib["failures"] == "1"
    assert [f.attrib["type"] for f in root.iter("failure")] == ["ROS-2"]
    assert {
        "name": "ROS-2",
        "status": "fail",
        "detail": CLAUSES["ROS-2"].title,
    } in report.to_json()["checks"]
    assert report.verdict == "fail"


def test_a_skipped_row_of_a_violated_clause_fails() -> None:
    finding = Finding("TC-5", "reward is nan")
    report = Report("t", (finding,), (CheckResult("TC-5", CheckStatus.SKIP, "not exercised"),))
    assert [(c.name, c.status) for c in report.checks] == [("TC-5", CheckStatus.FAIL)]


def test_a_failing_row_with_only_a_warning_passes_without_strict() -> None:
    warning = Finding("BAG-6", "a commit was missed")  # a SHOULD clause
    rows = clause_checks(["BAG-6"], [warning])
    lenient = Report("t", (warning,), rows)
    assert lenient.verdict == "pass"
    assert ET.fromstring(to_junit(lenient)).attrib["failures"] == "0"
    strict = Report("t", (warning,), rows, strict=True)
    assert strict.verdict == "fail"
    assert ET.fromstring(to_junit(strict)).attrib["failures"] == "1"


def test_a_failing_row_without_a_finding_still_fails_the_verdict() -> None:
    report = Report("t", (), (CheckResult("EV-2", CheckStatus.FAIL, "Grammar order"),))
    assert report.verdict == "fail"
    assert ET.fromstring(to_junit(report)).attrib["failures"] == "1"


# -- grouping ---------------------------------------------------------------------------------


def test_repeated_findings_make_one_group_with_count_first_last_and_examples() -> None:
    findings = [
        Finding("EV-5", f"step={k} expected {k - 1}", step=k, line=k) for k in range(1, 1001)
    ]
    (group,) = group_findings(findings)
    assert (group.count, group.first.line, group.last.line) == (1000, 1, 1000)
    assert [f.line for f in group.examples] == [1, 2, 3]
    entry = Report("t", (), (), groups=(group,)).to_json()["violations"][0]
    assert (entry["clause"], entry["count"], entry["line"]) == ("EV-5", 1000, 1)
    assert (entry["first"]["line"], entry["last"]["line"]) == (1, 1000)
    assert len(entry["examples"]) == 3


def test_distinct_messages_of_one_clause_are_bounded() -> None:
    groups = FindingGroups(max_examples=2, max_groups_per_clause=5)
    words = ["alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta"]
    for i in range(10_000):
        groups.add(Finding("TC-5", f"{words[i % len(words)]} {i}"))
    out = groups.groups()
    assert len(out) == 6  # five shapes and one group for the rest
    assert sum(g.count for g in out) == groups.total == 10_000
    assert all(len(g.examples) <= 2 for g in out)


def test_an_ungrouped_report_keeps_one_json_entry_per_finding() -> None:
    findings = (Finding("TC-5", "nan at 1", step=1), Finding("TC-5", "nan at 2", step=2))
    report = Report("t", findings, ())
    assert [v["step"] for v in report.to_json()["violations"]] == [1, 2]
    assert [v["count"] for v in report.to_json()["violations"]] == [1, 1]


def test_a_pass_with_unexercised_clauses_never_reads_as_a_plain_pass() -> None:
    from marlspec.conformance.render import render_text, verdict_word

    checks = (
        CheckResult("TC-5", CheckStatus.PASS, "Finite rewards"),
        CheckResult("API-2", CheckStatus.SKIP, "not exercised: no run reached a departure"),
        CheckResult("SP-3", CheckStatus.SKIP, "not exercised: no run reached state()"),
    )
    report = Report("t", (), checks)
    assert report.to_json()["verdict"] == "pass"  # the JSON contract keeps its two values
    assert verdict_word(report) == "PASS (2 clauses not exercised)"
    assert render_text(report).splitlines()[0].startswith("marlspec PASS (2 clauses not")
    assert verdict_word(Report("t", (), checks[:1])) == "PASS"
    failing = Report("t", (Finding("TC-5", "nan"),), checks)
    assert verdict_word(failing) == "FAIL"
