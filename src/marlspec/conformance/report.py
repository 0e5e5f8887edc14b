"""Reports: the verdict of a check, with its findings and what ran, and its JSON form.

The JSON schema (documented in ``docs/reading-a-finding.md``) is fixed by DESIGN.md: one object
with ``verdict``, ``violations`` (objects with ``clause``, ``message`` and, where known,
``episode``, ``step``, ``agent``, ``line``, ``reproducer``), ``checks`` (name and status),
``warnings``, and the marlspec and spec versions.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from marlspec.checks.findings import Finding
from marlspec.spec import SPEC_VERSION
from marlspec.spec.clauses import CLAUSES, Level
from marlspec.version import __version__


class ReproducerLike(Protocol):
    """What a report needs of a reproducer (:class:`~.script.Reproducer` and others)."""

    @property
    def seed(self) -> int: ...

    @property
    def steps(self) -> int: ...

    def to_json(self) -> dict[str, Any]: ...

    def snippet(self) -> str: ...


__all__ = ["CheckResult", "CheckStatus", "Report", "ReproducerLike", "clause_checks"]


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


@dataclass(frozen=True, slots=True)
class Report:
    """The result of checking one target.

    Attributes:
        target: what was checked (a file, an env target).
        findings: every finding, MUST and SHOULD.
        checks: what ran, each with its status.
        strict: whether SHOULD findings fail the verdict too.
    """

    target: str
    findings: tuple[Finding, ...]
    checks: tuple[CheckResult, ...]
    strict: bool = False
    meta: dict[str, Any] = field(default_factory=dict)
    reproducers: Mapping[str, ReproducerLike] = field(default_factory=dict)
    """The shrunk reproducer of each failing clause, where one exists."""

    @property
    def violations(self) -> tuple[Finding, ...]:
        """Findings that fail the verdict."""
        return tuple(f for f in self.findings if self.strict or f.level is Level.MUST)

    @property
    def warnings(self) -> tuple[Finding, ...]:
        """SHOULD findings that do not fail the verdict."""
        return tuple(f for f in self.findings if not self.strict and f.level is Level.SHOULD)

    @property
    def passed(self) -> bool:
        """Whether the target conforms."""
        return not self.violations

    @property
    def verdict(self) -> str:
        """``"pass"`` or ``"fail"``."""
        return "pass" if self.passed else "fail"

    def to_json(self) -> dict[str, Any]:
        """The report as the JSON object of DESIGN.md."""
        return {
            "verdict": self.verdict,
            "target": self.target,
            "violations": [self._violation_json(f) for f in self.violations],
            "warnings": [_finding_json(f) for f in self.warnings],
            "checks": [
                {"name": c.name, "status": c.status.value, "detail": c.detail} for c in self.checks
            ],
            "marlspec_version": __version__,
            "spec_version": SPEC_VERSION,
            **self.meta,
        }

    def _violation_json(self, finding: Finding) -> dict[str, Any]:
        out = _finding_json(finding)
        repro = self.reproducers.get(finding.clause)
        if repro is not None:
            out["reproducer"] = repro.to_json()
        return out

    def dumps(self) -> str:
        """The JSON text of :meth:`to_json`."""
        return json.dumps(self.to_json(), indent=2)


def _finding_json(finding: Finding) -> dict[str, Any]:
    out: dict[str, Any] = {
        "clause": finding.clause,
        "level": finding.level.value,
        "title": finding.spec.title,
        "message": finding.message,
    }
    for key in ("episode", "step", "agent", "line"):
        value = getattr(finding, key)
        if value is not None:
            out[key] = value
    return out


def clause_checks(
    clause_ids: Sequence[str], findings: Iterable[Finding]
) -> tuple[CheckResult, ...]:
    """One check per clause: ``fail`` if any finding has that clause, else ``pass``."""
    failed = {f.clause for f in findings}
    return tuple(
        CheckResult(
            cid, CheckStatus.FAIL if cid in failed else CheckStatus.PASS, CLAUSES[cid].title
        )
        for cid in clause_ids
    )
