"""Findings: what a check reports, always with a stable clause ID."""

from __future__ import annotations

import contextlib
import enum
import operator
from collections.abc import Iterable
from dataclasses import dataclass, replace

from marlspec.errors import ContractViolation
from marlspec.spec.clauses import Clause, Level, clause

__all__ = ["Finding", "FindingLog", "Mode", "brief"]


def brief(value: object, limit: int = 80) -> str:
    """``repr(value)`` for a finding's message, cut to ``limit`` characters, and never an error
    of its own: an env's value may have a ``__repr__`` that raises, or be an int too long for
    Python to print (over 4,300 digits); an int too long to read is given by its size."""
    try:
        text = repr(value)
    except Exception:  # the value's own __repr__ failed: say what it is instead
        text = f"<{type(value).__name__} whose repr() raised>"
        if isinstance(value, int):
            text = f"<an int of {value.bit_length()} bits>"
    if len(text) <= limit:
        return text
    if isinstance(value, int):
        return f"<an int of {value.bit_length()} bits>"
    return text[: limit - 3] + "..."


def _plain_str(value: object) -> str:
    """``value`` as an exact ``str`` (``str.__str__`` copies a subclass's characters without
    calling anything the subclass overrides)."""
    return str.__str__(value if isinstance(value, str) else str(value))


@dataclass(frozen=True, slots=True)
class Finding:
    """One violation of one clause.

    Attributes:
        clause: the clause ID, such as ``"TC-2"``; tests and tools key on it, never on prose.
        message: expected vs actual, and how to fix it.
        episode: episode index where it was seen, if known.
        step: step index where it was seen, if known.
        agent: the agent concerned, if any.
        line: 1-based line of a trace file, for findings about traces.
    """

    clause: str
    message: str
    episode: int | None = None
    step: int | None = None
    agent: str | None = None
    line: int | None = None

    def __post_init__(self) -> None:
        clause(self.clause)  # unknown IDs are a bug in the check that made the finding
        # plain str and int only: a finding crosses from the checked child to the checker's
        # process, where an instance of the user's str subclass (an agent id an agent made up)
        # would import the user's module to unpickle (and is refused there: conformance.transfer)
        for name in ("clause", "message", "agent"):
            value = getattr(self, name)
            if value is not None and type(value) is not str:
                object.__setattr__(self, name, _plain_str(value))
        for name in ("episode", "step", "line"):
            value = getattr(self, name)
            if value is not None and type(value) is not int:
                with contextlib.suppress(TypeError):  # an exact int since Python 3.10
                    object.__setattr__(self, name, operator.index(value))

    def __reduce__(self) -> tuple[type[Finding], tuple[object, ...]]:
        # unpickled through __init__, so __post_init__ checks what a child sent (a frozen
        # dataclass's own state would be set as is: an unknown clause, a str subclass)
        return (
            Finding,
            (self.clause, self.message, self.episode, self.step, self.agent, self.line),
        )

    @property
    def spec(self) -> Clause:
        """The clause this finding is about."""
        return clause(self.clause)

    @property
    def level(self) -> Level:
        """MUST findings fail a run; SHOULD findings are warnings."""
        return clause(self.clause).level

    def where(self) -> str:
        """A short location such as ``episode 2, step 7, agent 'a1'`` (empty if unknown)."""
        parts = []
        if self.line is not None:
            parts.append(f"line {self.line}")
        if self.episode is not None:
            parts.append(f"episode {self.episode}")
        if self.step is not None:
            parts.append(f"step {self.step}")
        if self.agent is not None:
            parts.append(f"agent {self.agent!r}")
        return ", ".join(parts)

    def __str__(self) -> str:
        where = self.where()
        return (
            f"{self.clause} [{where}] {self.message}" if where else f"{self.clause} {self.message}"
        )


class Mode(enum.StrEnum):
    """What a validator does with a finding."""

    STRICT = "strict"
    """Raise :class:`~marlspec.errors.ContractViolation` on the first MUST finding."""
    COLLECT = "collect"
    """Record every finding and go on."""


class FindingLog:
    """Where validators put their findings; in strict mode a MUST finding raises."""

    __slots__ = (
        "_per_clause",
        "episode",
        "findings",
        "max_per_clause",
        "mode",
        "step",
        "suppressed",
    )

    def __init__(self, mode: Mode = Mode.STRICT, *, max_per_clause: int = 100) -> None:
        self.mode = Mode(mode)
        self.findings: list[Finding] = []
        self.max_per_clause = max_per_clause
        self.suppressed: dict[str, int] = {}
        """Findings not kept because their clause already had ``max_per_clause``, counted."""
        self._per_clause: dict[str, int] = {}
        self.episode: int | None = None
        self.step: int | None = None

    def at(self, episode: int | None, step: int | None) -> None:
        """Set the location given to findings that do not carry their own."""
        self.episode = episode
        self.step = step

    def report(self, findings: Iterable[Finding]) -> None:
        """Record ``findings``; raise ``ContractViolation`` for MUST ones in strict mode."""
        batch = [
            f
            if f.episode is not None or self.episode is None
            else replace(f, episode=self.episode, step=self.step if f.step is None else f.step)
            for f in findings
        ]
        if not batch:
            return
        for finding in batch:
            seen = self._per_clause.get(finding.clause, 0)
            self._per_clause[finding.clause] = seen + 1
            if seen < self.max_per_clause:
                self.findings.append(finding)
            else:
                self.suppressed[finding.clause] = self.suppressed.get(finding.clause, 0) + 1
        if self.mode is Mode.STRICT:
            must = [f for f in batch if f.level is Level.MUST]
            if must:
                raise ContractViolation(must)

    def clear(self) -> None:
        """Forget every finding (a new run starts)."""
        self.findings.clear()
        self.suppressed.clear()
        self._per_clause.clear()

    def clauses(self) -> list[str]:
        """The clause IDs found so far, in order, without repeats."""
        return list(dict.fromkeys(f.clause for f in self.findings))
