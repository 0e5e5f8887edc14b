"""RosbagReplayEnv: a bag as a PettingZoo ParallelEnv, and the agent that replays its actions.

The env replays the bag's episodes; the actions it is given do not change what comes next (a
log cannot be steered). In **logged-action mode** the joint action is the bag's own
(:class:`LoggedActionAgent`); in **evaluation mode** an agent under test acts and each step's
:class:`BagStep` extras carry the logged actions next to it (:class:`AgreementMeter` compares
them).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo.utils.env import ParallelEnv

from marlspec.checks.findings import Finding
from marlspec.contracts.frozen import EMPTY
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import AgentId
from marlspec.errors import ContractViolation
from marlspec.trainer.agent import ActionRequest

from .bag import Storage
from .bagopen import open_bag
from .errors import EpisodeCut, ReplayError
from .frames import Episode, Replay, StepFrame
from .mapping import RecordedRunMapping, ReplayMapping, TopicMapping, load_mapping
from .recorded import load_recorded_replay
from .timeline import load_topic_replay
from .typedefs import TypeChoice

__all__ = ["BagStep", "LoggedActionAgent", "RosbagReplayEnv", "load_replay"]


@dataclass(frozen=True, slots=True)
class BagStep:
    """Typed extras of every replayed record: where in the bag it came from.

    Attributes:
        log_time_ns: the log time of the record's step boundary (ns).
        commit: the commit index at the boundary (commit rule with an index field), else None.
        logged_actions: the bag's joint action for the step (empty for a reset).
        recorded_extras: for a recording, the extras the original record carried, as
            ``{"module.QualifiedName": {field: value}}`` (for example the ROS connector's commit
            indices); replay does not import their classes.
    """

    log_time_ns: int
    commit: int | None = None
    logged_actions: Mapping[AgentId, Any] = field(default_factory=lambda: EMPTY)
    recorded_extras: Mapping[str, Any] = field(default_factory=lambda: EMPTY)


def load_replay(
    path: str | Path, mapping: ReplayMapping, types: TypeChoice | None = None
) -> tuple[Replay, Storage]:
    """Open the bag at ``path`` and load what ``mapping`` reads (the bag is closed after);
    ``types``: definitions that override the bag's (BAG-11).

    Raises:
        ReplayError: bad path, bad mapping, rosbags missing.
        ContractViolation: BAG-1 to BAG-4.
    """
    with open_bag(path, mapping.typestore, types) as bag:
        if isinstance(mapping, RecordedRunMapping):
            return load_recorded_replay(bag, mapping), bag.storage
        return load_topic_replay(bag, mapping), bag.storage


class RosbagReplayEnv(ParallelEnv[AgentId, Any, Any]):  # type: ignore[misc]
    """A rosbag2 bag replayed as a PettingZoo ``ParallelEnv``.

    ``reset(seed=s)`` replays episode ``s % episodes`` (so ``Trainer.run(episodes, seed=0)``
    replays them in order); ``reset()`` without a seed replays the next one, and
    ``options={"episode": k}`` episode ``k``. The bag is read once, when the env is made.

    Args:
        path: a rosbag2 bag directory, or a ``.mcap`` or ``.db3`` file.
        mapping: a mapping, or the path of a mapping file (TOML, or YAML with PyYAML).
        exact: for recordings: an episode the original trainer cut (step limit, stop, failure)
            or that the recording ends in raises :class:`EpisodeCut` at the step the recording
            lacks, so the replayed StepData stream is exactly the recorded one. Without it
            (the default, what any ParallelEnv consumer expects) the last recorded step of
            such an episode truncates every agent still live, and episodes with no step are
            skipped.
        types: definitions that override the bag's (``.msg`` files, the typestore's; BAG-11).

    Raises:
        ReplayError: bad path, bad mapping, rosbags missing.
        ContractViolation: the bag breaks BAG-1 to BAG-4 (its findings say how).
    """

    metadata = {"name": "rosbag_replay_v0", "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        path: str | Path,
        mapping: ReplayMapping | str | Path,
        *,
        exact: bool = False,
        types: TypeChoice | None = None,
    ) -> None:
        if isinstance(mapping, str | Path):
            mapping = load_mapping(mapping)
        if not isinstance(mapping, TopicMapping | RecordedRunMapping):
            raise ReplayError(
                f"mapping must be a TopicMapping, a RecordedRunMapping or a file path, got "
                f"{type(mapping).__name__}"
            )
        self.path = Path(path)
        self.mapping = mapping
        self.exact = exact
        replay, self.storage = load_replay(path, mapping, types)
        self._replay = replay
        episodes = replay.episodes
        if not exact:
            episodes = tuple(ep for ep in episodes if ep.has_reset and (ep.steps or not ep.cut))
        if not episodes:
            raise ContractViolation(
                [Finding("BAG-4", "the recording holds no episode with a step to replay")]
            )
        self._episodes: tuple[Episode, ...] = episodes
        self.possible_agents = list(replay.possible_agents)
        self.agents: list[AgentId] = []
        self.state_space = replay.state_space
        self._next = 0
        self._episode: Episode | None = None
        self._index = -1
        self._t = 0
        self._state: Any = None
        self._extras: tuple[BagStep, ...] = ()
        self._frame: StepFrame | None = None
        if replay.has_state:  # offers_state() reads the class: only this one defines state()
            self.__class__ = _StatefulReplayEnv

    # -- what the bag holds ---------------------------------------------------------------

    @property
    def findings(self) -> tuple[Finding, ...]:
        """Findings made while loading that do not stop the replay (BAG-5, BAG-6, BAG-8)."""
        return self._replay.findings

    @property
    def checkpoints(self) -> tuple[tuple[int, str], ...]:
        """A recording's ``(transitions, StepData digest)`` checkpoints (BAG-7)."""
        return self._replay.checkpoints

    @property
    def kind(self) -> str:
        """``"topics"`` (a topic mapping) or ``"recorded"`` (a marlspec recording)."""
        return self._replay.kind

    @property
    def num_episodes(self) -> int:
        """How many episodes the env replays."""
        return len(self._episodes)

    @property
    def num_steps(self) -> int:
        """How many steps the bag holds over all replayed episodes."""
        return sum(ep.steps for ep in self._episodes)

    @functools.cache  # noqa: B019 - one space object per agent, by design (SP-5)
    def observation_space(self, agent: AgentId) -> Any:
        return self._replay.observation_spaces[agent]

    @functools.cache  # noqa: B019
    def action_space(self, agent: AgentId) -> Any:
        return self._replay.action_spaces[agent]

    # -- the ParallelEnv API ----------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[AgentId, Any], dict[AgentId, Any]]:
        count = len(self._episodes)
        if options and "episode" in options:
            index = int(options["episode"]) % count
        elif seed is not None:
            index = seed % count
        else:
            index = self._next % count
        self._next = index + 1
        self._index, self._t = index, 0
        episode = self._episodes[index]
        self._episode = episode
        if not episode.has_reset:
            self.agents = []
            raise EpisodeCut(index, None, episode.cut or "failed")
        frame = episode.reset_frame()
        self.agents = list(frame.agents)
        self._state = frame.state
        self._extras = (
            BagStep(frame.log_time_ns, frame.commit, EMPTY, frame.recorded_extras or EMPTY),
        )
        self._frame = None
        return dict(frame.observations), dict(frame.infos)

    def logged_actions(self) -> Mapping[AgentId, Any]:
        """The bag's joint action for the step about to be taken."""
        episode = self._episode
        if episode is None:
            raise ReplayError("call reset() before logged_actions()")
        if self._t >= episode.steps:
            return EMPTY
        return episode.logged_actions(self._t)

    def step(
        self, actions: dict[AgentId, Any]
    ) -> tuple[
        dict[AgentId, Any],
        dict[AgentId, Any],
        dict[AgentId, Any],
        dict[AgentId, Any],
        dict[AgentId, Any],
    ]:
        episode = self._episode
        if episode is None:
            raise ReplayError("call reset() before step()")
        t = self._t
        if t >= episode.steps:
            raise EpisodeCut(self._index, t, episode.cut or "done")
        frame = episode.step_frame(t)  # fresh dicts every step: handed over as they are
        if episode.cut and not self.exact and t == episode.steps - 1 and frame.agents:
            frame = _truncate_live(frame)
        self._t = t + 1
        self.agents = list(frame.agents)
        self._state = frame.state
        self._frame = frame
        return frame[0], frame[1], frame[2], frame[3], frame[4]

    def marlspec_extras(self) -> tuple[BagStep, ...]:
        """The :class:`BagStep` of the last reset or step."""
        frame = self._frame
        if frame is not None:  # built on demand: a bare loop never pays for it
            self._extras = (
                BagStep(
                    frame.log_time_ns,
                    frame.commit,
                    frame.logged_actions,
                    frame.recorded_extras or EMPTY,
                ),
            )
            self._frame = None
        return self._extras

    def close(self) -> None:
        self.agents = []


class _StatefulReplayEnv(RosbagReplayEnv):
    """The replay env of a recording whose env offered ``state()``."""

    def state(self) -> np.ndarray:
        state: np.ndarray = self._state
        return state


def _truncate_live(frame: StepFrame) -> StepFrame:
    """The frame with every agent still live truncated and gone (the data ends here)."""
    live = set(frame.agents)
    truncations = {a: bool(v) or a in live for a, v in frame.truncations.items()}
    truncations.update(dict.fromkeys(live, True))
    return frame._replace(truncations=truncations, agents=())


class LoggedActionAgent:
    """Acts with the bag's logged actions (logged-action mode).

    It reads nothing of the records (``reads = Needs.NONE``: only the request's agent ids,
    always captured), so a trainer that only replays captures no observation copies, infos,
    state or extras for it; a subclass that reads more declares it.

    Args:
        env: the replay env whose logged actions to take.
    """

    reads = Needs.NONE

    def __init__(self, env: RosbagReplayEnv) -> None:
        self.env = env

    def get_action(self, request: ActionRequest) -> dict[AgentId, Any]:
        # past the end of a cut episode there is no logged action; the env's step() then
        # raises EpisodeCut before the placeholder None reaches any transition
        logged = self.env.logged_actions()
        return {a: logged.get(a) for a in request.agents}
