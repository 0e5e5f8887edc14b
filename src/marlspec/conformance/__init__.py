"""The conformance suite: certify third-party envs, agents and trainers."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from marlspec import _lazy

if TYPE_CHECKING:
    from .agent_check import AGENT_CLAUSES, AgentReproducer, check_agent
    from .check import (
        ENV_CLAUSES,
        PROFILES,
        Profile,
        check_env,
        replay_reproducer,
        replay_reproducers,
    )
    from .junit import to_junit
    from .remote import EnvHost, RemoteAdapter
    from .report import (
        CheckResult,
        CheckStatus,
        FindingGroup,
        FindingGroups,
        Report,
        clause_checks,
        group_findings,
    )
    from .script import Reproducer, load_reproducers, save_reproducers
    from .targets import env_factory, load_target
    from .traces import EV_CLAUSES, check_trace, check_trace_events
    from .transfer import Unpicklable


def __getattr__(name: str) -> Any:  # the names above load on first use (marlspec._lazy)
    return _lazy.resolve(__name__, name)


def __dir__() -> list[str]:
    return _lazy.names(__name__)


__all__ = [
    "AGENT_CLAUSES",
    "ENV_CLAUSES",
    "EV_CLAUSES",
    "PROFILES",
    "AgentReproducer",
    "CheckResult",
    "CheckStatus",
    "EnvHost",
    "FindingGroup",
    "FindingGroups",
    "Profile",
    "RemoteAdapter",
    "Report",
    "Reproducer",
    "Unpicklable",
    "check_agent",
    "check_env",
    "check_trace",
    "check_trace_events",
    "clause_checks",
    "env_factory",
    "group_findings",
    "load_reproducers",
    "load_target",
    "replay_reproducer",
    "replay_reproducers",
    "save_reproducers",
    "to_junit",
]
