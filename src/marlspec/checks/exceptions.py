"""Findings for exceptions the trainer reported (TO, EXC, and contract violations raised)."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

from marlspec.contracts.events import Source
from marlspec.contracts.records import ExceptionInfo
from marlspec.errors import ContractViolation, StepTimeout

from .findings import Finding

__all__ = ["exception_findings"]

_EXC_CLAUSE = {Source.ENV: "EXC-1", Source.AGENT: "EXC-2", Source.CALLBACK: "EXC-3"}


def exception_findings(
    infos: Iterable[ExceptionInfo], *, known: Iterable[Finding] = (), interrupts: bool = False
) -> list[Finding]:
    """The findings that reported exceptions stand for.

    A ``ContractViolation`` stands for its own findings (skipping those already in ``known``,
    such as a strict validator's, which its log holds); a ``StepTimeout`` for TO-1; any other
    exception for EXC-1 (env), EXC-2 (agent) or EXC-3 (callback) by its source, with the
    exception's notes (an adapter notes one that ``env.state()`` raised). An interrupt
    (a ``BaseException`` that is not an ``Exception``, such as ``KeyboardInterrupt``) is the
    user's, not the component's: it stands for no clause, unless ``interrupts`` is true.

    Args:
        infos: the reported exceptions.
        known: findings already logged (a strict validator's), not repeated.
        interrupts: count a ``BaseException`` that is not an ``Exception`` (``SystemExit``,
            ``KeyboardInterrupt``, ``GeneratorExit``) as the component's too. True in
            marlspec's supervised children, where no interrupt can come from the user: the
            component raised it.
    """
    seen = {id(f) for f in known}
    out: list[Finding] = []
    for info in infos:
        episode, step = info.origin_episode, info.origin_step
        error = info.error
        if isinstance(error, ContractViolation):
            out += [
                f if f.episode is not None else replace(f, episode=episode, step=step)
                for f in error.findings
                if id(f) not in seen
            ]
        elif isinstance(error, StepTimeout):
            out.append(Finding("TO-1", f"{error} (raised in {info.phase.value})", episode, step))
        elif info.source in _EXC_CLAUSE and (interrupts or isinstance(error, Exception)):
            out.append(
                Finding(
                    _EXC_CLAUSE[info.source],
                    f"{info.source.value} raised {type(error).__name__}: {error} in "
                    f"{info.phase.value}{_notes(error)}",
                    episode,
                    step,
                )
            )
    return out


def _notes(error: BaseException) -> str:
    """The exception's notes (``add_note``), each after a ``"; "``: where it really came from,
    such as ``env.state()`` read inside a step."""
    notes = getattr(error, "__notes__", None)
    if not isinstance(notes, list | tuple):
        return ""
    return "".join(f"; {note}" for note in notes)
