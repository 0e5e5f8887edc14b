"""The event vocabulary of the trainer, and the context an exception is reported with."""

from __future__ import annotations

import enum

__all__ = ["Event", "Phase", "Scope", "Source"]


class Event(enum.StrEnum):
    """The nine trainer events. Each value is also the name of the listener hook."""

    TRAIN_START = "on_train_start"
    EPISODE_START = "on_episode_start"
    RESET = "on_reset"
    BEFORE_STEP = "before_step"
    AFTER_STEP = "after_step"
    EPISODE_END = "on_episode_end"
    FLUSH = "on_flush"
    TRAIN_END = "on_train_end"
    EXCEPTION = "on_exception"


class Scope(enum.StrEnum):
    """The grammar scope an event belongs to; it fixes which indices the event carries."""

    RUN = "run"
    """``episode`` and ``step`` are both ``None``."""
    EPISODE = "episode"
    """``episode`` is set, ``step`` is ``None``."""
    STEP = "step"
    """Both are set."""


class Phase(enum.StrEnum):
    """Where in the loop an exception arose."""

    TRAIN_START = "on_train_start"
    ENV_BUILD = "env.build"
    EPISODE_START = "on_episode_start"
    ENV_RESET = "env.reset"
    RESET = "on_reset"
    BEFORE_STEP = "before_step"
    GET_ACTION = "get_action"
    ENV_STEP = "env.step"
    VALIDATION = "validation"
    """A strict validator rejected a ``ResetData`` or ``StepData`` before it was emitted."""
    AFTER_STEP = "after_step"
    EPISODE_END = "on_episode_end"
    FLUSH = "on_flush"
    TRAIN_END = "on_train_end"
    EXCEPTION = "on_exception"


class Source(enum.StrEnum):
    """Which component raised."""

    ENV = "env"
    AGENT = "agent"
    CALLBACK = "callback"
    VALIDATOR = "validator"
