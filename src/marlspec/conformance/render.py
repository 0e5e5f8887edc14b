"""Human rendering of reports: a table grouped by clause family, on stderr.

Rich decides on colour: none when the stream is not a terminal or ``NO_COLOR`` is set.
"""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from marlspec.spec.clauses import Family

from .report import Report

__all__ = ["render_report", "stderr_console"]


def stderr_console() -> Console:
    """The console for human output (stderr, so ``--json -`` keeps stdout clean)."""
    return Console(stderr=True, highlight=False)


def render_report(report: Report, console: Console) -> None:
    """Print the report's findings grouped by family, then the verdict line."""
    if report.findings:
        table = Table(title=f"marlspec findings: {report.target}", title_justify="left")
        for column in ("family", "clause", "level", "where", "message"):
            table.add_column(column, overflow="fold")
        order = {f.value: i for i, f in enumerate(Family)}
        for finding in sorted(
            report.findings, key=lambda f: order.get(f.spec.family.value, len(order))
        ):
            table.add_row(
                finding.spec.family.value,
                finding.clause,
                finding.level.value,
                finding.where() or "-",
                finding.message,
            )
        console.print(table)
    ran = len(report.checks)
    failed = sum(1 for c in report.checks if c.status == "fail")
    style = "bold green" if report.passed else "bold red"
    console.print(
        f"[{style}]{report.verdict.upper()}[/] {report.target}: {ran} checks, {failed} failed, "
        f"{len(report.violations)} violation(s), {len(report.warnings)} warning(s)"
    )
