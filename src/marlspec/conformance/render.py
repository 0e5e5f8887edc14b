"""Human rendering of reports: a table grouped by clause family, on stderr.

Rich decides on colour: none when the stream is not a terminal or ``NO_COLOR`` is set.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import IO, cast

from rich.console import Console
from rich.markup import escape as _markup_escape
from rich.table import Table

from marlspec.outputs import HUMAN_STDERR
from marlspec.spec.clauses import Family

from .report import CELL_ROW, Report

__all__ = [
    "render_check_details",
    "render_fault_matrix",
    "render_report",
    "render_text",
    "shorten",
    "status_line",
    "stderr_console",
    "verdict_word",
]


_CONTROLS = {
    code: f"\\x{code:02x}" for code in (*range(0x20), *range(0x7F, 0xA0)) if chr(code) not in "\n\t"
}
"""C0 and C1 control characters (newline and tab aside) as their escapes: an env's message
with ``ESC[8m`` in it would otherwise hide everything printed after it on a terminal."""


def escape(text: str) -> str:
    """``text`` safe to print in rich markup: no markup of its own, no terminal control."""
    return _markup_escape(text.translate(_CONTROLS))


def stderr_console(width: int | None = None) -> Console:
    """The console for human output: stderr (so ``--json -`` keeps stdout clean), written
    best-effort (:data:`~marlspec.outputs.HUMAN_STDERR`: a broken stderr loses the table, not
    the exit code); no highlighting and no emoji codes (a path's ``:smile:`` stays as it is)."""
    stream = cast("IO[str]", HUMAN_STDERR)  # the file methods rich calls, not all of IO's
    return Console(file=stream, highlight=False, emoji=False, width=width)


@contextlib.contextmanager
def status_line(
    console: Console | None, command: str, first: str, *, enabled: bool = True
) -> Iterator[Callable[[str], None] | None]:
    """A spinner with the elapsed time and a line of status (``command: message``) on
    ``console`` while the block runs, for long work; the function it yields changes the line.
    Nothing is drawn, and ``None`` yielded, when ``console`` is ``None`` or no terminal (a log,
    a pipe), or ``enabled`` is false."""
    if console is None or not enabled or not console.is_terminal:
        yield None
        return
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    with Progress(
        SpinnerColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task(f"{command}: {first}")
        yield lambda message: bar.update(task, description=f"{command}: {message}")


SHOWN = 2000
"""Characters of a message the human report shows: rich lays a table cell out in time that
grows with the square of its length (a 6 MB exception message: a minute), and nobody reads
past a screen of it; the JSON report keeps it whole."""


def shorten(text: str, limit: int = SHOWN) -> str:
    """``text``, cut after ``limit`` characters with a note of how many more there are."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text) - limit} more characters: the JSON report has them all)"


def render_report(report: Report, console: Console) -> None:
    """Print the report's findings grouped by family, then the verdict line.

    One row per finding group: a finding repeated many times is one row with its count and the
    places of its first and last occurrence.
    """
    if report.groups:
        counted = any(g.count > 1 for g in report.groups)
        table = Table(title=f"marlspec findings: {escape(report.target)}", title_justify="left")
        columns = ("family", "clause", "level", "where", *(("count",) if counted else ()))
        for column in (*columns, "message"):
            table.add_column(column, overflow="fold")
        order = {f.value: i for i, f in enumerate(Family)}
        for group in sorted(
            report.groups, key=lambda g: order.get(g.spec.family.value, len(order))
        ):
            where = group.first.where() or "-"
            if group.count > 1:
                where += f" to {group.last.where() or '-'}"
            table.add_row(
                group.spec.family.value,
                group.clause,
                group.level.value,
                escape(shorten(where)),
                *((str(group.count),) if counted else ()),
                escape(shorten(group.message)),
            )
        console.print(table)
    grouped = {g.clause for g in report.groups}
    for check in report.checks:
        if check.status == "fail" and check.name not in grouped:
            console.print(f"  {escape(check.name)} failed: {escape(shorten(check.detail))}")
    ran = len(report.checks)
    failed = sum(1 for c in report.checks if c.status == "fail")
    skipped = sum(1 for c in report.checks if c.status == "skip")
    not_checked = f", {skipped} not checked" if skipped else ""
    violations = sum(g.count for g in report.violation_groups)
    warnings = sum(g.count for g in report.warning_groups)
    style = "bold green" if report.passed else "bold red"
    console.print(
        f"[{style}]{verdict_word(report)}[/] {escape(report.target)}: {ran} checks, "
        f"{failed} failed{not_checked}, {violations} violation(s), {warnings} warning(s)"
    )


_MATRIX_COLUMNS = (
    ("fault", "label"),
    ("steps", "steps"),
    ("t/o", "timeouts"),
    ("hang", "hangs"),
    ("ref", "refusals"),
    ("inc", "incomplete"),
    ("rec", "recovered"),
    ("max s", "max_step_s"),
)


def _matrix_cell(key: str, value: object) -> str:
    if key == "recovered":
        return "yes" if value else "no"
    if key == "max_step_s" and isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def render_fault_matrix(report: Report, console: Console) -> None:
    """Print the fault matrix of a ``--faults`` report (its JSON ``fault_matrix`` rows)."""
    rows = report.meta.get("fault_matrix")
    if not rows:
        return
    table = Table(
        title="fault matrix (t/o: timeouts, ref: refusals, inc: incomplete, rec: recovered)",
        title_justify="left",
    )
    for title, _ in _MATRIX_COLUMNS:
        table.add_column(title, no_wrap=True)
    table.add_column("violations", overflow="fold", min_width=10)
    for row in rows:
        cells = [_matrix_cell(key, row[key]) for _, key in _MATRIX_COLUMNS]
        idle = row.get("exercised") is False
        violations = ", ".join(f"{c} x{n}" for c, n in row["violations"].items()) or (
            (
                "none; NOT EXERCISED ("
                + ("no step met it" if row.get("injected") else "no fault fired")
                + ")"
            )
            if idle
            else "none"
        )
        table.add_row(*(escape(c) for c in cells), escape(violations))
    console.print(table)


def verdict_word(report: Report) -> str:
    """``FAIL``, ``PASS``, or ``PASS (n clauses not exercised)`` (``... and m fault cells``, or
    fault cells alone): not exercised never reads as passed, even in the one word a log shows."""
    if not report.passed:
        return "FAIL"
    skipped = [c.name for c in report.checks if c.status == "skip"]
    cells = sum(1 for name in skipped if name.startswith(CELL_ROW))
    counted = [(len(skipped) - cells, "clause"), (cells, "fault cell")]
    parts = [f"{n} {what}{'s' if n != 1 else ''}" for n, what in counted if n]
    return f"PASS ({' and '.join(parts)} not exercised)" if parts else "PASS"


LONGEST_SNIPPET = 4000
"""A reproducer's snippet longer than this (a determinism reproducer of hundreds of steps is
tens of kB) is not printed when ``--save-repro`` saved it: the terminal gets where it is."""


def render_check_details(
    report: Report, console: Console, *, saved: str | None, replay: bool = True
) -> None:
    """After the table of ``marlspec check``: coverage, skipped clauses, reproducers."""
    coverage = report.meta.get("coverage", {})
    if coverage:
        reached = [k.replace("_", " ") for k, v in coverage.items() if v]
        missed = [k.replace("_", " ") for k, v in coverage.items() if not v]
        console.print(f"exercised: {escape(', '.join(reached)) or 'nothing'}")
        if missed:
            console.print(f"not exercised: {escape(', '.join(missed))}")
    skipped = [c for c in report.checks if c.status == "skip"]
    for check in skipped:
        console.print(f"  {escape(check.name)}: {escape(shorten(check.detail))}")
    for clause_id, repro in report.reproducers.items():
        snippet = repro.snippet()
        if saved and len(snippet) > LONGEST_SNIPPET:  # in the file: the terminal gets its size
            console.print(
                f"\n[bold]reproducer for {clause_id}[/] (seed {repro.seed}, {repro.steps} "
                f"step(s)): saved to {escape(saved)} ({len(snippet):,} characters as a snippet, "
                "too long to print)"
            )
            continue
        console.print(
            f"\n[bold]reproducer for {clause_id}[/] (seed {repro.seed}, {repro.steps} step(s)):"
        )
        console.print(snippet, markup=False, highlight=False, soft_wrap=True)
    if report.reproducers and replay:
        where = saved or "PATH"
        hint = "" if saved else " (save it first with --save-repro PATH)"
        console.print(
            f"replay: marlspec check {report.target} --replay-repro {where}{hint}", markup=False
        )


def render_text(report: Report) -> str:
    """The report as plain text (for pytest failures and logs): verdict, findings, reproducers."""
    lines = [f"marlspec {verdict_word(report)}: {report.target}"]
    for group in report.violation_groups:
        lines.append(f"  {shorten(str(group))}")
    for group in report.warning_groups:
        lines.append(f"  (warning) {shorten(str(group))}")
    grouped = {g.clause for g in report.groups}
    for check in report.checks:
        if check.status == "fail" and check.name not in grouped:
            lines.append(f"  {check.name} failed: {shorten(check.detail)}")
    for clause_id, repro in report.reproducers.items():
        lines.append(f"reproducer for {clause_id} (seed {repro.seed}):")
        lines.extend("    " + line for line in repro.snippet().splitlines())
    return "\n".join(lines)
