"""The event-driven trainer: Trainer, the agent protocol, callbacks and the dispatcher."""

from __future__ import annotations

from .agent import ActionRequest, Agent, agent_view
from .control import RunControl
from .dispatcher import Dispatcher
from .hooks import HOOK_NAMES, Callback
from .summary import RunSummary
from .timeout import CallGuard
from .trainer import Trainer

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
