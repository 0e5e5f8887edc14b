"""The exception tree of marlspec: one root, shallow branches.

Every error marlspec raises on purpose derives from :class:`MarlspecError`, so a caller can
catch the kit's errors without catching everything else.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from marlspec.checks.findings import Finding

__all__ = [
    "ContractViolation",
    "LoadError",
    "MarlspecError",
    "SpecError",
    "StepTimeout",
    "TraceFormatError",
]


class MarlspecError(Exception):
    """Root of every exception marlspec raises on purpose."""


class SpecError(MarlspecError):
    """The machine-readable spec is inconsistent (a bug in marlspec, never in user code)."""


class ContractViolation(MarlspecError):
    """A component broke a MUST clause of the spec.

    Attributes:
        findings: the findings that caused the violation, each with its clause ID.
    """

    def __init__(self, findings: Sequence[Finding]) -> None:
        if not findings:
            raise ValueError("ContractViolation needs at least one finding")
        self.findings: tuple[Finding, ...] = tuple(findings)
        first = self.findings[0]
        more = f" (+{len(self.findings) - 1} more)" if len(self.findings) > 1 else ""
        super().__init__(f"{first.clause}: {first.message}{more}")

    @property
    def clause(self) -> str:
        """The clause ID of the first finding."""
        return self.findings[0].clause


class StepTimeout(MarlspecError):
    """An environment call did not return within its bound (clause family TO).

    Attributes:
        call: which env call timed out (``"reset"`` or ``"step"``).
        timeout: the bound in seconds.
    """

    def __init__(self, call: str, timeout: float) -> None:
        self.call = call
        self.timeout = timeout
        super().__init__(f"env.{call}() did not return within {timeout:g} s")


class TraceFormatError(MarlspecError):
    """A trace file is not valid JSON Lines or a record has fields of the wrong type.

    Attributes:
        line: 1-based line number of the offending line.
    """

    def __init__(self, line: int, message: str) -> None:
        self.line = line
        super().__init__(f"line {line}: {message}")


class LoadError(MarlspecError):
    """A target (env, agent, file) named on the command line could not be loaded."""
