"""The event-driven trainer: Trainer, the agent protocol, callbacks and the dispatcher."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from marlspec import _lazy

if TYPE_CHECKING:
    from .agent import ActionRequest, Agent, agent_view
    from .control import RunControl
    from .dispatcher import Dispatcher
    from .hooks import HOOK_NAMES, Callback
    from .summary import RunSummary
    from .timeout import CallGuard
    from .trainer import Trainer


def __getattr__(name: str) -> Any:  # the names above load on first use (marlspec._lazy)
    return _lazy.resolve(__name__, name)


def __dir__() -> list[str]:
    return _lazy.names(__name__)


__all__ = [
    "HOOK_NAMES",
    "ActionRequest",
    "Agent",
    "CallGuard",
    "Callback",
    "Dispatcher",
    "RunControl",
    "RunSummary",
    "Trainer",
    "agent_view",
]
