"""JUnit XML for CI systems: one test case per check, failures with their findings.

The test cases are the report's checks, which the report has reconciled with its findings (see
:class:`~.report.Report`): every violated clause is a failing test case, whatever its family,
and ``failures`` is non-zero exactly when the verdict is ``fail``. A failure lists the clause's
finding groups, one line each (a repeated finding is one line with its count), so the file stays
small however many findings a run had.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

from marlspec.spec.clauses import CLAUSES

from .report import CheckStatus, Report

__all__ = ["load_error_junit", "to_junit"]

_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def _xml(text: str) -> str:
    """``text`` with the characters XML 1.0 cannot hold written as ``\\xNN`` escapes."""
    return _NOT_XML.sub(lambda m: f"\\x{ord(m.group()):02x}", text)


def to_junit(report: Report, *, suite: str = "marlspec") -> str:
    """The report as a JUnit XML document (``<testsuites>`` with one ``<testsuite>``)."""
    by_clause: dict[str, list[str]] = {}
    for group in report.groups:
        by_clause.setdefault(group.clause, []).append(str(group))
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
        name=_xml(f"{suite}: {report.target}"),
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
            name=_xml(f"{check.name} {title}"),
            time="0",
        )
        lines = by_clause.get(check.name, [])
        if check.status is CheckStatus.FAIL:
            failure = ET.SubElement(
                case,
                "failure",
                message=_xml(lines[0] if lines else check.detail),
                type=_xml(check.name),
            )
            repro = report.reproducers.get(check.name)
            failure.text = _xml(
                "\n".join(lines or [check.detail])
                + (f"\n\nreproducer:\n{repro.snippet()}" if repro else "")
            )
        elif check.status is CheckStatus.SKIP:
            ET.SubElement(case, "skipped", message=_xml(check.detail))
        elif lines:  # a SHOULD finding on a passing clause: keep it visible
            ET.SubElement(case, "system-out").text = _xml("\n".join(lines))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"


def load_error_junit(
    target: str,
    message: str,
    *,
    suite: str = "marlspec",
    error_type: str = "LoadError",
    case: str = "load",
) -> str:
    """A JUnit document for a check that could not run or finish (exit 2, 3, ``128 + N``): one
    test case in error.

    Written in place of the report, so a CI job that reads ``--junit`` sees an error, never a
    file a previous run left there.
    """
    root = ET.Element("testsuites", name=suite, tests="1", failures="0", errors="1", skipped="0")
    suite_el = ET.SubElement(
        root,
        "testsuite",
        name=_xml(f"{suite}: {target}"),
        tests="1",
        failures="0",
        errors="1",
        skipped="0",
        time="0",
    )
    case_el = ET.SubElement(suite_el, "testcase", classname="marlspec", name=case, time="0")
    error = ET.SubElement(case_el, "error", type=error_type, message=_xml(message))
    error.text = _xml(message)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n"
