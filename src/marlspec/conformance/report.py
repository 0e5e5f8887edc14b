"""Reports: the verdict of a check, with its findings and what ran, and its JSON form.

The JSON schema (documented in ``docs/reading-a-finding.md``) is fixed by DESIGN.md: one object
with ``verdict``, ``violations`` (objects with ``clause``, ``message`` and, where known,
``episode``, ``step``, ``agent``, ``line``, ``reproducer``), ``checks`` (name and status),
``warnings``, and the marlspec and spec versions. The text is strict JSON: a number that is not
finite (NaN, an infinity) anywhere in it is written as the string ``"NaN"``, ``"Infinity"`` or
``"-Infinity"``, as the replay's transition dump writes one (``json.dumps``' default ``NaN`` is not
JSON: a strict reader refuses the whole report).

One source for every face of a report: the verdict, the JSON ``checks``, the table and the
JUnit failures all read :attr:`Report.checks`, which the report itself reconciles with its
findings when it is made (every violated clause has a failing row, a row is failing only when
its clause has a violation or its producer said so), so they cannot disagree.

Repeated findings are grouped here too (:class:`FindingGroups`): same clause and same message
shape (the message with its numbers blanked) make one :class:`FindingGroup` with a count, the
first and last place and a few examples, in bounded memory however many findings come in.
"""

from __future__ import annotations

import enum
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from marlspec.checks.findings import Finding
from marlspec.spec import SPEC_VERSION
from marlspec.spec.clauses import CLAUSES, Clause, Level
from marlspec.version import __version__


class ReproducerLike(Protocol):
    """What a report needs of a reproducer (:class:`~.script.Reproducer` and others)."""

    @property
    def seed(self) -> int: ...

    @property
    def steps(self) -> int: ...

    def to_json(self) -> dict[str, Any]: ...

    def snippet(self) -> str: ...


__all__ = [
    "CELL_ROW",
    "CheckResult",
    "CheckStatus",
    "FindingGroup",
    "FindingGroups",
    "Report",
    "ReproducerLike",
    "clause_checks",
    "group_findings",
    "message_shape",
]


CELL_ROW = "faults "
"""How the name of a fault cell's check row begins (``faults stall=2.5``): a row of the fault
matrix, not a clause."""


class CheckStatus(enum.StrEnum):
    """Outcome of one check."""

    PASS = "pass"  # noqa: S105 - a status, not a password
    FAIL = "fail"
    SKIP = "skip"


@dataclass(frozen=True, slots=True)
class CheckResult:
    """One check that ran (usually one clause)."""

    name: str
    status: CheckStatus
    detail: str = ""


# -- grouping repeated findings -------------------------------------------------------------

_NUMBER = re.compile(r"\d+")


def message_shape(message: str) -> str:
    """The message with every number replaced by ``#``: findings of one bug share a shape."""
    return _NUMBER.sub("#", message)


@dataclass(frozen=True, slots=True)
class FindingGroup:
    """Findings of one clause with one message shape.

    Attributes:
        first: the first finding of the group (its message stands for the group).
        last: the last one (``first`` when ``count`` is 1).
        count: how many findings the group stands for.
        examples: the first few findings, ``first`` included.
    """

    first: Finding
    last: Finding
    count: int
    examples: tuple[Finding, ...]

    @classmethod
    def single(cls, finding: Finding) -> FindingGroup:
        """A group of one finding."""
        return cls(finding, finding, 1, (finding,))

    @property
    def clause(self) -> str:
        """The clause ID of every finding in the group."""
        return self.first.clause

    @property
    def spec(self) -> Clause:
        """The clause of the group."""
        return self.first.spec

    @property
    def level(self) -> Level:
        """The level of the group's clause."""
        return self.first.level

    @property
    def message(self) -> str:
        """The first finding's message."""
        return self.first.message

    def __str__(self) -> str:
        if self.count == 1:
            return str(self.first)
        last = self.last.where() or "an unknown place"
        return f"{self.first} ({self.count} times in all; the last at {last})"


class _Open:
    """A group being filled (mutable; :meth:`FindingGroups.groups` freezes it)."""

    __slots__ = ("count", "examples", "first", "last")

    def __init__(self, finding: Finding) -> None:
        self.first = finding
        self.last = finding
        self.count = 1
        self.examples = [finding]


class FindingGroups:
    """Groups findings as they come, in memory bounded by the number of groups, not findings.

    Findings of one clause with the same :func:`message_shape` make one group. A clause gets at
    most ``max_groups_per_clause`` groups; findings of further shapes are counted in one last
    group of that clause (whose message is the first of them).

    Args:
        max_examples: findings kept per group (the first ones).
        max_groups_per_clause: distinct shapes kept per clause before the overflow group.
    """

    __slots__ = ("_groups", "_shapes", "max_examples", "max_groups_per_clause", "total")

    def __init__(self, *, max_examples: int = 3, max_groups_per_clause: int = 10) -> None:
        self.max_examples = max(1, max_examples)
        self.max_groups_per_clause = max(1, max_groups_per_clause)
        self.total = 0
        """How many findings were added."""
        self._groups: dict[tuple[str, str | None], _Open] = {}
        self._shapes: dict[str, int] = {}

    def add(self, finding: Finding) -> None:
        """Count one finding into its group."""
        self.total += 1
        key: tuple[str, str | None] = (finding.clause, message_shape(finding.message))
        group = self._groups.get(key)
        if group is None:
            shapes = self._shapes.get(finding.clause, 0)
            if shapes >= self.max_groups_per_clause:
                key = (finding.clause, None)
                group = self._groups.get(key)
            if group is None:
                self._groups[key] = _Open(finding)
                if key[1] is not None:
                    self._shapes[finding.clause] = shapes + 1
                return
        group.count += 1
        group.last = finding
        if len(group.examples) < self.max_examples:
            group.examples.append(finding)

    def extend(self, findings: Iterable[Finding]) -> None:
        """Count several findings."""
        for finding in findings:
            self.add(finding)

    def groups(self) -> tuple[FindingGroup, ...]:
        """The groups so far, in the order their first findings came."""
        return tuple(
            FindingGroup(g.first, g.last, g.count, tuple(g.examples)) for g in self._groups.values()
        )


def group_findings(findings: Iterable[Finding], **bounds: int) -> tuple[FindingGroup, ...]:
    """Group ``findings`` (see :class:`FindingGroups`; ``bounds`` are its keyword arguments)."""
    groups = FindingGroups(**bounds)
    groups.extend(findings)
    return groups.groups()


# -- the report -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Report:
    """The result of checking one target.

    Attributes:
        target: what was checked (a file, an env target).
        findings: every finding, MUST and SHOULD (for a report made from ``groups``: the
            examples the groups kept).
        checks: what ran, each with its status, reconciled with the findings when the report
            is made: a clause with a violation has a failing row (one is added at the end for
            a clause the producer gave none), and a row given as failing whose clause has only
            warnings passes (with ``(warning)``). The verdict fails exactly when a row fails.
        strict: whether SHOULD findings fail the verdict too.
        groups: the findings grouped (see :class:`FindingGroups`); when left empty, each
            finding is its own group. When given, ``findings`` is made from their examples.
    """

    target: str
    findings: tuple[Finding, ...]
    checks: tuple[CheckResult, ...]
    strict: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    reproducers: Mapping[str, ReproducerLike] = field(default_factory=dict)
    """The shrunk reproducer of each failing clause, where one exists."""
    groups: tuple[FindingGroup, ...] = ()

    def __post_init__(self) -> None:
        if self.groups:
            examples = tuple(f for g in self.groups for f in g.examples)
            object.__setattr__(self, "findings", examples)
        else:
            singles = tuple(FindingGroup.single(f) for f in self.findings)
            object.__setattr__(self, "groups", singles)
        violated = dict.fromkeys(g.clause for g in self.violation_groups)
        warned = {g.clause for g in self.warning_groups}
        object.__setattr__(self, "checks", _reconcile(self.checks, violated, warned))

    def _fails(self, level: Level) -> bool:
        return self.strict or level is Level.MUST

    @property
    def violations(self) -> tuple[Finding, ...]:
        """Findings that fail the verdict."""
        return tuple(f for f in self.findings if self._fails(f.level))

    @property
    def warnings(self) -> tuple[Finding, ...]:
        """SHOULD findings that do not fail the verdict."""
        return tuple(f for f in self.findings if not self._fails(f.level))

    @property
    def violation_groups(self) -> tuple[FindingGroup, ...]:
        """Groups of findings that fail the verdict."""
        return tuple(g for g in self.groups if self._fails(g.level))

    @property
    def warning_groups(self) -> tuple[FindingGroup, ...]:
        """Groups of SHOULD findings that do not fail the verdict."""
        return tuple(g for g in self.groups if not self._fails(g.level))

    @property
    def passed(self) -> bool:
        """Whether the target conforms: no check failed (every violation fails its check)."""
        return not any(c.status is CheckStatus.FAIL for c in self.checks)

    @property
    def verdict(self) -> str:
        """``"pass"`` or ``"fail"``."""
        return "pass" if self.passed else "fail"

    def to_json(self) -> dict[str, Any]:
        """The report as the JSON object of DESIGN.md."""
        return {
            "verdict": self.verdict,
            "target": self.target,
            "violations": [self._violation_json(g) for g in self.violation_groups],
            "warnings": [_group_json(g) for g in self.warning_groups],
            "checks": [
                {"name": c.name, "status": c.status.value, "detail": c.detail} for c in self.checks
            ],
            "marlspec_version": __version__,
            "spec_version": SPEC_VERSION,
            **self.meta,
        }

    def _violation_json(self, group: FindingGroup) -> dict[str, Any]:
        out = _group_json(group)
        repro = self.reproducers.get(group.clause)
        if repro is not None:
            out["reproducer"] = repro.to_json()
        return out

    def dumps(self) -> str:
        """The JSON text of :meth:`to_json`, strict (a non-finite number as a string)."""
        return json.dumps(_strict(self.to_json()), indent=2, allow_nan=False)


_NON_FINITE = {math.inf: "Infinity", -math.inf: "-Infinity"}


def _strict(value: Any) -> Any:
    """``value`` with each float that is not finite replaced by its name (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else _NON_FINITE.get(value, "NaN")
    if isinstance(value, Mapping):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_strict(v) for v in value]
    return value


def _reconcile(
    checks: Sequence[CheckResult], violated: Mapping[str, None], warned: set[str]
) -> tuple[CheckResult, ...]:
    out: list[CheckResult] = []
    for given in checks:
        row = given
        if given.name in violated:
            if given.status is not CheckStatus.FAIL:
                row = CheckResult(given.name, CheckStatus.FAIL, _title(given.name))
        elif given.status is CheckStatus.FAIL and given.name in warned:
            row = CheckResult(given.name, CheckStatus.PASS, f"{_title(given.name)} (warning)")
        out.append(row)
    named = {c.name for c in out}
    out += [CheckResult(c, CheckStatus.FAIL, _title(c)) for c in violated if c not in named]
    return tuple(out)


def _title(clause_id: str) -> str:
    spec = CLAUSES.get(clause_id)
    return spec.title if spec is not None else clause_id


def _place(finding: Finding) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in ("episode", "step", "agent", "line"):
        value = getattr(finding, key)
        if value is not None:
            out[key] = value
    return out


def _group_json(group: FindingGroup) -> dict[str, Any]:
    out: dict[str, Any] = {
        "clause": group.clause,
        "level": group.level.value,
        "title": group.spec.title,
        "message": group.message,
        **_place(group.first),
        "count": group.count,
    }
    if group.count > 1:
        out["first"] = _place(group.first)
        out["last"] = _place(group.last)
        out["examples"] = [{"message": f.message, **_place(f)} for f in group.examples]
    return out


def clause_checks(
    clause_ids: Sequence[str], findings: Iterable[Finding]
) -> tuple[CheckResult, ...]:
    """One check per clause: ``fail`` if any finding has that clause, else ``pass``.

    A :class:`Report` made with these rows passes the rows of clauses with only warnings.
    """
    failed = {f.clause for f in findings}
    return tuple(
        CheckResult(
            cid, CheckStatus.FAIL if cid in failed else CheckStatus.PASS, CLAUSES[cid].title
        )
        for cid in clause_ids
    )
