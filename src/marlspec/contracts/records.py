"""Typed records the trainer hands to listeners, one per event.

All are frozen, slotted dataclasses. Their mappings are :class:`ReadOnlyDict` and their arrays
read-only copies, so a listener cannot change what another listener sees. Every record has
``event``, ``episode`` and ``step``: exactly the fields of a trace line.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, TypeAlias

import numpy as np

from marlspec.contracts.events import Event, Phase, Scope, Source
from marlspec.contracts.extras import EMPTY_EXTRAS, Extras

if TYPE_CHECKING:
    from marlspec.contracts.env_spec import EnvSpec
    from marlspec.trainer.control import RunControl

__all__ = [
    "AgentId",
    "EndReason",
    "EpisodeEnd",
    "EpisodeStart",
    "EventRecord",
    "ExceptionInfo",
    "Flush",
    "ResetData",
    "RunStatus",
    "StepData",
    "StepStart",
    "TrainEnd",
    "TrainStart",
]

AgentId: TypeAlias = str
"""An agent name as the env spells it (PettingZoo's ``AgentID``)."""


class EndReason(enum.StrEnum):
    """Why an episode ended."""

    DONE = "done"
    """Every agent terminated or truncated (the env ended it)."""
    STEP_LIMIT = "step_limit"
    """The trainer's ``max_steps`` was reached: learners should treat it as a truncation."""
    STOPPED = "stopped"
    """A listener requested a stop."""
    FAILED = "failed"
    """An exception ended it."""


class RunStatus(enum.StrEnum):
    """How a run ended."""

    COMPLETED = "completed"
    STOPPED = "stopped"
    TIMED_OUT = "timed_out"
    """A step timed out and the env could not be rebuilt (no factory)."""
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class TrainStart:
    """Payload of ``on_train_start``.

    Attributes:
        episodes: how many episodes the run will attempt.
        seed: the run seed; episode ``i`` resets with ``seed + i`` (``None``: unseeded).
        env: the env's agent ids and spaces.
        control: call ``control.request_stop(reason)`` to end the run at the next step boundary.
    """

    event: ClassVar[Event] = Event.TRAIN_START
    episodes: int
    seed: int | None
    env: EnvSpec
    control: RunControl = field(repr=False, compare=False)

    @property
    def episode(self) -> None:
        return None

    @property
    def step(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class EpisodeStart:
    """Payload of ``on_episode_start``; ``seed`` is what ``reset`` will be given."""

    event: ClassVar[Event] = Event.EPISODE_START
    episode: int
    seed: int | None

    @property
    def step(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class ResetData:
    """Payload of ``on_reset``: the initial state of an episode, complete for every live agent.

    Attributes:
        agents: live agents after reset.
        active: agents that act at step 0 (all live agents for a parallel env; the agent on
            turn for an AEC env).
        observations: an observation for every agent in ``active`` (for a parallel env, every
            live agent).
        infos: an info dict for every agent in ``active``.
        state: the global state when the env offers ``state()``, else ``None``.
        extras: typed user payloads (see :class:`Extras`).
    """

    event: ClassVar[Event] = Event.RESET
    episode: int
    agents: tuple[AgentId, ...]
    active: tuple[AgentId, ...]
    observations: Mapping[AgentId, Any]
    infos: Mapping[AgentId, Mapping[str, Any]]
    state: np.ndarray | None = None
    extras: Extras = EMPTY_EXTRAS

    @property
    def step(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class StepStart:
    """Payload of ``before_step``: what the agents are about to act on."""

    event: ClassVar[Event] = Event.BEFORE_STEP
    episode: int
    step: int
    agents: tuple[AgentId, ...]
    observations: Mapping[AgentId, Any]
    infos: Mapping[AgentId, Mapping[str, Any]]


@dataclass(frozen=True, slots=True)
class StepData:
    """Payload of ``after_step``: one complete, temporally consistent transition.

    Attributes:
        episode: episode index within the run (0, 1, ...).
        step: step index within the episode (0, 1, ...).
        agents: the agents active at ``before_step``; every mapping below covers them.
        observations: each active agent's observation the action was computed from.
        actions: the joint action, exactly one entry per active agent.
        rewards: each active agent's reward (a finite number); may also hold rewards the env
            gave to other known agents (an AEC env rewards the waiting player too).
        terminations: ``True`` where the agent reached a terminal state of the MDP.
        truncations: ``True`` where the episode was cut for an agent (time limit) without a
            terminal state: bootstrap from ``next_observations``.
        infos: the info dict the env returned with this step, per agent.
        next_observations: each active agent's observation after the step (its final
            observation when it terminated or truncated), plus those of agents that act next.
        next_agents: live agents after the step.
        state: global state before the step when the env offers ``state()``.
        next_state: global state after the step when the env offers ``state()``.
        extras: typed user payloads (for example ROS commit indices).
    """

    event: ClassVar[Event] = Event.AFTER_STEP
    episode: int
    step: int
    agents: tuple[AgentId, ...]
    observations: Mapping[AgentId, Any]
    actions: Mapping[AgentId, Any]
    rewards: Mapping[AgentId, float]
    terminations: Mapping[AgentId, bool]
    truncations: Mapping[AgentId, bool]
    infos: Mapping[AgentId, Mapping[str, Any]]
    next_observations: Mapping[AgentId, Any]
    next_agents: tuple[AgentId, ...]
    state: np.ndarray | None = None
    next_state: np.ndarray | None = None
    extras: Extras = EMPTY_EXTRAS

    def done(self, agent: AgentId) -> bool:
        """Whether ``agent`` terminated or truncated at this step."""
        return bool(self.terminations[agent] or self.truncations[agent])


@dataclass(frozen=True, slots=True)
class EpisodeEnd:
    """Payload of ``on_episode_end``.

    Attributes:
        steps: complete steps in the episode.
        reason: why it ended.
        returns: the sum of each agent's rewards over the complete steps.
    """

    event: ClassVar[Event] = Event.EPISODE_END
    episode: int
    steps: int
    reason: EndReason
    returns: Mapping[AgentId, float]

    @property
    def step(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class Flush:
    """Payload of ``on_flush``: finish buffered work for the episode before returning."""

    event: ClassVar[Event] = Event.FLUSH
    episode: int

    @property
    def step(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class TrainEnd:
    """Payload of ``on_train_end``: emitted exactly once after ``on_train_start``."""

    event: ClassVar[Event] = Event.TRAIN_END
    status: RunStatus
    episodes: int
    steps: int

    @property
    def episode(self) -> None:
        return None

    @property
    def step(self) -> None:
        return None


@dataclass(frozen=True, slots=True)
class ExceptionInfo:
    """Payload of ``on_exception``: an exception with the context it arose in.

    Attributes:
        scope: the grammar scope the report is emitted in; it fixes ``episode`` and ``step``.
        episode: the episode index when ``scope`` is EPISODE or STEP, else ``None``.
        step: the step index when ``scope`` is STEP, else ``None``.
        phase: where the exception arose.
        source: which component raised.
        error: the exception itself.
        recoverable: whether the exception is of a recoverable type (``StepTimeout`` by
            default): the run goes on with the next episode unless the env that timed out
            cannot be rebuilt (no factory), in which case it ends with status ``timed_out``.
        origin_episode: the episode the exception arose in (also for a run-scope report).
        origin_step: the step the exception arose in, if any.
    """

    event: ClassVar[Event] = Event.EXCEPTION
    scope: Scope
    episode: int | None
    step: int | None
    phase: Phase
    source: Source
    error: BaseException
    recoverable: bool
    origin_episode: int | None = None
    origin_step: int | None = None


EventRecord: TypeAlias = (
    TrainStart
    | EpisodeStart
    | ResetData
    | StepStart
    | StepData
    | EpisodeEnd
    | Flush
    | TrainEnd
    | ExceptionInfo
)
"""Any event payload; ``record.event`` tells which."""
