"""JUnit XML for CI systems: one test case per clause, failures with their findings."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from marlspec.spec.clauses import CLAUSES

from .report import CheckStatus, Report

__all__ = ["to_junit"]


def to_junit(report: Report, *, suite: str = "marlspec") -> str:
    """The report as a JUnit XML document (``<testsuites>`` with one ``<testsuite>``)."""
    by_clause: dict[str, list[str]] = {}
    for finding in report.findings:
        by_clause.setdefault(finding.clause, []).append(str(finding))
    failures = sum(1 for c in report.checks if c.status is CheckStatus.FAIL)
    skipped = sum(1 for c in report.checks if c.status is CheckStatus.SKIP)
    root = ET.Element(
        "testsuites",
        name=suite,
        tests=str(len(report.checks)),
        failures=str(failures),
        errors="0",
        skipped=str(skipped),
    )
    seconds = str(report.meta.get("seconds", 0))
    suite_el = ET.SubElement(
        root,
        "testsuite",
        name=f"{suite}: {report.target}",
        tests=str(len(report.checks)),
        failures=str(failures),
        errors="0",
        skipped=str(skipped),
        time=seconds,
    )
    for check in report.checks:
        clause = CLAUSES.get(check.name)
        family = clause.family.value if clause is not None else "other"
        title = clause.title if clause is not None else check.detail
        case = ET.SubElement(
            suite_el,
            "testcase",
            classname=f"marlspec.{family}",
            name=f"{check.name} {title}",
            time="0",
        )
        lines = by_clause.get(check.name, [])
        if check.status is CheckStatus.FAIL:
            failure = ET.SubElement(
                case, "failure", message=lines[0] if lines else check.detail, type=check.name
            )
            repro = report.reproducers.get(check.name)
            failure.text = "\n".join(lines) + (
                f"\n\nreproducer:\n{repro.snippet()}" if repro else ""
            )
        elif check.status is CheckStatus.SKIP:
            ET.SubElement(case, "skipped", message=check.detail)
        elif lines:  # a SHOULD finding on a passing clause: keep it visible
            ET.SubElement(case, "system-out").text = "\n".join(lines)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
