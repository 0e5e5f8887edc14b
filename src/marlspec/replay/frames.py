"""What a loaded bag offers the replay env: episodes of frames, whatever the mapping kind.

Both loaders (:mod:`~marlspec.replay.timeline` for topic mappings, :mod:`~marlspec.replay.recorded`
for marlspec recordings) produce a :class:`Replay`; the env only walks its episodes. Frames are
internal hot-path records (``NamedTuple``, like the adapters' outcomes); listeners never see them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId

__all__ = ["Episode", "Replay", "ResetFrame", "StepFrame"]


class ResetFrame(NamedTuple):
    """What ``reset`` returns for an episode, and when (log time) it was."""

    observations: dict[AgentId, Any]
    infos: dict[AgentId, Any]
    agents: tuple[AgentId, ...]
    state: Any
    log_time_ns: int
    commit: int | None
    recorded_extras: Mapping[str, Any] | None = None


class StepFrame(NamedTuple):
    """What ``step`` returns for one step; ``agents`` are live after it."""

    observations: dict[AgentId, Any]
    rewards: dict[AgentId, Any]
    terminations: dict[AgentId, Any]
    truncations: dict[AgentId, Any]
    infos: dict[AgentId, Any]
    agents: tuple[AgentId, ...]
    state: Any
    logged_actions: Mapping[AgentId, Any]
    log_time_ns: int
    commit: int | None
    recorded_extras: Mapping[str, Any] | None = None


class Episode(Protocol):
    """One replayable episode."""

    @property
    def steps(self) -> int:
        """How many steps the bag holds for it."""
        ...

    @property
    def cut(self) -> str | None:
        """``None`` when the episode ends with every agent done at its last step; otherwise
        how the original run cut it (``"step_limit"``, ``"stopped"``, ``"failed"``, ``"cut"``)."""
        ...

    @property
    def has_reset(self) -> bool:
        """Whether the bag holds the episode's reset (a recorded reset can have failed)."""
        ...

    def reset_frame(self) -> ResetFrame:
        """The episode's initial frame."""
        ...

    def logged_actions(self, step: int) -> Mapping[AgentId, Any]:
        """The logged joint action of ``step``."""
        ...

    def step_frame(self, step: int) -> StepFrame:
        """The outcome of ``step`` (0-based)."""
        ...


@dataclass(frozen=True, slots=True)
class Replay:
    """A loaded bag.

    Attributes:
        possible_agents: the agent ids.
        observation_spaces: per agent.
        action_spaces: per agent.
        has_state: whether the env offers ``state()``.
        state_space: the state space, if any.
        episodes: the episodes, in order.
        findings: findings made while loading that do not stop the replay (BAG-5, BAG-6,
            BAG-8).
        checkpoints: ``(transitions, digest)`` pairs a recording holds (BAG-7).
        kind: ``"topics"`` or ``"recorded"``.
    """

    possible_agents: tuple[AgentId, ...]
    observation_spaces: Mapping[AgentId, Any]
    action_spaces: Mapping[AgentId, Any]
    has_state: bool
    state_space: Any
    episodes: tuple[Episode, ...]
    findings: tuple[Finding, ...] = ()
    checkpoints: tuple[tuple[int, str], ...] = ()
    kind: str = "topics"
