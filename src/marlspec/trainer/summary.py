"""RunSummary: what ``Trainer.run`` returns."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId, ExceptionInfo, RunStatus
from marlspec.spec.clauses import Level

__all__ = ["RunSummary"]


@dataclass(frozen=True, slots=True)
class RunSummary:
    """The result of one run.

    Attributes:
        status: how the run ended.
        episodes: episodes begun.
        steps: complete steps over all episodes.
        returns: per episode, each agent's summed reward.
        findings: every finding the validators recorded (collect mode), then those that the
            reported exceptions stand for (see ``checks.exception_findings``).
        exceptions: every exception reported through ``on_exception``.
        unreported: exceptions raised while closing that could not be reported (a listener
            raising in ``on_exception`` or ``on_train_end``, a second failure in one scope).
        stop_reason: the reason given to ``request_stop``, if any.
    """

    status: RunStatus
    episodes: int
    steps: int
    returns: tuple[Mapping[AgentId, float], ...]
    findings: tuple[Finding, ...]
    exceptions: tuple[ExceptionInfo, ...]
    unreported: tuple[BaseException, ...] = ()
    stop_reason: str | None = None

    @property
    def violations(self) -> tuple[Finding, ...]:
        """Findings of MUST clauses."""
        return tuple(f for f in self.findings if f.level is Level.MUST)

    @property
    def warnings(self) -> tuple[Finding, ...]:
        """Findings of SHOULD clauses."""
        return tuple(f for f in self.findings if f.level is Level.SHOULD)

    @property
    def ok(self) -> bool:
        """Completed or stopped, with no MUST finding."""
        return self.status in (RunStatus.COMPLETED, RunStatus.STOPPED) and not self.violations
