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
    "EnvCrashed",
    "LoadError",
    "MarlspecError",
    "NotCapturedError",
    "ReadOnlyError",
    "RemoteError",
    "SpecError",
    "StepTimeout",
    "TraceFormatError",
    "frame_site",
]


def frame_site(filename: str, line: int | str, function: str) -> str:
    """One frame of a hung call, as :attr:`StepTimeout.where` lists them:
    ``step (envs/slow.py:12)`` (the file's last two path parts)."""
    return f"{function} ({'/'.join(filename.split('/')[-2:])}:{line})"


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
        where: where the call was when it was given up (innermost frames first; empty when
            not known).
    """

    def __init__(self, call: str, timeout: float, where: str = "") -> None:
        self.call = call
        self.timeout = timeout
        self.where = where
        at = f"; it was in {where}" if where else ""
        super().__init__(f"env.{call}() did not return within {timeout:g} s{at}")


class TraceFormatError(MarlspecError):
    """A trace file is not valid JSON Lines or a record has fields of the wrong type.

    Attributes:
        line: 1-based line number of the offending line.
    """

    def __init__(self, line: int, message: str) -> None:
        self.line = line
        super().__init__(f"line {line}: {message}")


class ReadOnlyError(MarlspecError, TypeError):
    """A write into a mapping that belongs to a marlspec contract (a ``ReadOnlyDict``).

    A ``TypeError``, as for any immutable object. ``marlspec check-agent`` tells a refused write
    (AG-2) from an exception the agent raised itself (EXC-2) by where it was raised, not by this
    class or its message (``conformance/agent_clauses.py``).
    """


class LoadError(MarlspecError):
    """A target (env, agent, file) named on the command line could not be loaded."""


class EnvCrashed(MarlspecError):
    """The process that hosted the env under test died (a segfault, ``os._exit``...).

    Attributes:
        exitcode: the process exit code (negative: killed by that signal).
        output: the last lines the process wrote.
    """

    def __init__(
        self, call: str, exitcode: int | None, output: str = "", how: str | None = None
    ) -> None:
        self.exitcode = exitcode
        self.output = output
        if how is None:  # else: the supervisor killed it, and says why
            how = (
                "unknown"
                if exitcode is None
                else (f"signal {-exitcode}" if exitcode < 0 else f"exit code {exitcode}")
            )
        tail = f"; last output: {output.strip().splitlines()[-1][:200]}" if output.strip() else ""
        super().__init__(f"the env process died during {call}() ({how}){tail}")


class RemoteError(MarlspecError):
    """An exception raised by the env in its child process, carried back as text.

    Attributes:
        type_name: the name of the exception's class.
        remote_traceback: the traceback in the child, as text.
    """

    def __init__(self, type_name: str, message: str, remote_traceback: str = "") -> None:
        self.type_name = type_name
        self.remote_traceback = remote_traceback
        super().__init__(f"{type_name}: {message}")


class NotCapturedError(MarlspecError, LookupError):
    """A listener read a record field that no listener declared in its ``reads``, so the trainer
    did not capture it (see :class:`marlspec.contracts.Needs`)."""
