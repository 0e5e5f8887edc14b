"""QMIX's data side: the team layout (spaces -> fixed-size vectors), episodes and their buffer.

Everything here runs on the acting thread and is cheap: a :class:`TeamLayout` turns one step's
observations, masks and actions into fixed-size rows (agent ``i`` of ``possible_agents`` is row
``i``; agents that are not active have zero rows and are masked out of the loss), an
:class:`EpisodeBuilder` collects the rows of the running episode, and the finished, immutable
:class:`Episode` goes into the :class:`EpisodeBuffer`. :func:`collate` pads a sample of episodes
into tensors, on the learner's side.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import AgentId, StepData

from .qmix_errors import QMIXInputError, TorchUnavailable

try:
    import torch
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

__all__ = ["Batch", "Episode", "EpisodeBuffer", "EpisodeBuilder", "TeamLayout", "collate"]

TeamReward = Callable[[Mapping[AgentId, float]], float]


def _raw_mask(observation: Any, info: Mapping[str, Any]) -> Any:
    if isinstance(observation, Mapping) and "action_mask" in observation:
        return observation["action_mask"]
    if "action_mask" in info:
        return info["action_mask"]
    return None


class TeamLayout:
    """How one team's spaces map to the fixed-size vectors QMIX's networks read.

    Raises:
        QMIXInputError: when an action space is not ``Discrete``, or the agents' action spaces
            differ in size (one shared agent network has one output per action).
    """

    def __init__(self, spec: EnvSpec) -> None:
        self.agents: tuple[AgentId, ...] = tuple(spec.possible_agents)
        if not self.agents:
            raise QMIXInputError("QMIX needs at least one agent; the env has none")
        self.index = {agent: i for i, agent in enumerate(self.agents)}
        self.obs_spaces = dict(spec.observation_spaces)
        self.action_spaces = dict(spec.action_spaces)
        sizes = set()
        for agent in self.agents:
            space = self.action_spaces[agent]
            if not isinstance(space, spaces.Discrete):
                raise QMIXInputError(
                    f"QMIX needs a Discrete action space for every agent; {agent!r} has "
                    f"{space!r} (discretise it, e.g. with a few fixed commands)"
                )
            sizes.add(int(space.n))
        if len(sizes) != 1:
            raise QMIXInputError(
                "QMIX's shared agent network needs every agent to have the same number of "
                f"actions; the env's Discrete spaces have {sorted(sizes)}"
            )
        self.n_agents = len(self.agents)
        self.n_actions = sizes.pop()
        self.obs_dim = max(int(spaces.flatdim(self.obs_spaces[a])) for a in self.agents)
        self.state_dim: int | None = None
        """Fixed by the first state seen (:meth:`state_row`)."""

    # -- one step's rows --------------------------------------------------------------------

    def obs_rows(
        self, agents: Sequence[AgentId], observations: Mapping[AgentId, Any]
    ) -> np.ndarray:
        """``(n_agents, obs_dim)`` float32: each active agent's flattened observation, else 0."""
        rows = np.zeros((self.n_agents, self.obs_dim), dtype=np.float32)
        for agent in agents:
            flat = np.asarray(spaces.flatten(self.obs_spaces[agent], observations[agent]))
            rows[self.index[agent], : flat.size] = flat.reshape(-1)
        return rows

    def mask_rows(
        self,
        agents: Sequence[AgentId],
        observations: Mapping[AgentId, Any],
        infos: Mapping[AgentId, Mapping[str, Any]],
    ) -> np.ndarray:
        """``(n_agents, n_actions)`` bool: the allowed actions (all, where no mask is offered).

        Raises:
            QMIXInputError: a mask offered for some active agents but not for others, a mask of
                the wrong length, or a mask that allows no action.
        """
        rows = np.ones((self.n_agents, self.n_actions), dtype=bool)
        raw = {a: _raw_mask(observations[a], infos.get(a, {})) for a in agents}
        offered = [a for a in agents if raw[a] is not None]
        if offered and len(offered) != len(agents):
            missing = [a for a in agents if raw[a] is None]
            raise QMIXInputError(
                "QMIX needs an action_mask for every active agent once any agent has one "
                f"(its target takes the max over each agent's allowed actions): {offered} have "
                f"one, {missing} do not"
            )
        for agent in offered:
            mask = np.asarray(raw[agent]).reshape(-1)
            if mask.size != self.n_actions:
                raise QMIXInputError(
                    f"QMIX needs an action_mask of {self.n_actions} entries (one per action); "
                    f"{agent!r} has one of {mask.size}"
                )
            if not mask.any():
                raise QMIXInputError(f"the action_mask of {agent!r} allows no action")
            rows[self.index[agent]] = mask.astype(bool)
        return rows

    def state_row(self, state: Any, obs_rows: np.ndarray) -> np.ndarray:
        """The global state as a flat float32 vector: ``env.state()`` when the env offers it,
        else the concatenated observation rows.

        Raises:
            QMIXInputError: a state whose size differs from the first state seen.
        """
        row = obs_rows.reshape(-1) if state is None else np.asarray(state, np.float32).reshape(-1)
        if self.state_dim is None:
            self.state_dim = int(row.size)
        elif row.size != self.state_dim:
            raise QMIXInputError(
                f"QMIX needs a global state of one fixed shape (its mixer's input); got "
                f"{np.shape(state) if state is not None else row.shape} of {row.size} values "
                f"after states of {self.state_dim}"
            )
        return row.astype(np.float32, copy=False)

    def action_index(self, agent: AgentId, action: Any) -> int:
        """The 0-based index of ``action`` in ``agent``'s ``Discrete`` space."""
        return int(action) - int(self.action_spaces[agent].start)

    def action_of(self, agent: AgentId, index: int) -> int:
        """The action with 0-based ``index`` in ``agent``'s ``Discrete`` space."""
        return int(self.action_spaces[agent].start) + int(index)


# -- episodes -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Episode:
    """One finished episode of ``T`` steps, in the layout's rows (never changed once built).

    Attributes:
        obs: ``(T + 1, n_agents, obs_dim)``; row ``T`` is what the last step bootstraps from.
        actions: ``(T, n_agents)`` action indices (0 where an agent was not active).
        prev_actions: ``(T + 1, n_agents)`` each agent's last action before each step (``-1``:
            none yet), what acting feeds back as the previous action.
        avail: ``(T + 1, n_agents, n_actions)`` the allowed actions.
        active: ``(T + 1, n_agents)`` which rows hold an agent.
        state: ``(T + 1, state_dim)`` the global state.
        reward: ``(T,)`` the team reward.
        terminal: ``(T,)`` true where no agent is left to bootstrap from (all terminated).
    """

    obs: np.ndarray
    actions: np.ndarray
    prev_actions: np.ndarray
    avail: np.ndarray
    active: np.ndarray
    state: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray

    @property
    def steps(self) -> int:
        """The number of transitions ``T``."""
        return int(self.reward.shape[0])


class EpisodeBuilder:
    """Collects the rows of the running episode, one :class:`~marlspec.StepData` at a time.

    Args:
        layout: the team layout.
        team_reward: turns the per-agent rewards of one step into the team reward.
    """

    def __init__(self, layout: TeamLayout, team_reward: TeamReward) -> None:
        self.layout = layout
        self.team_reward = team_reward
        self._rows: list[tuple[np.ndarray, ...]] = []
        self._last: tuple[np.ndarray, ...] | None = None

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, data: StepData, request_infos: Mapping[AgentId, Mapping[str, Any]]) -> None:
        """Add one transition; ``request_infos`` are the infos the actions were chosen with."""
        lay = self.layout
        unknown = [a for a in data.agents if a not in lay.index]
        if unknown:
            raise QMIXInputError(
                f"QMIX needs a fixed team (the env's possible_agents); {unknown} are not in it"
            )
        obs = lay.obs_rows(data.agents, data.observations)
        avail = lay.mask_rows(data.agents, data.observations, request_infos)
        active = np.zeros(lay.n_agents, dtype=bool)
        actions = np.zeros(lay.n_agents, dtype=np.int64)
        for agent in data.agents:
            active[lay.index[agent]] = True
            actions[lay.index[agent]] = lay.action_index(agent, data.actions[agent])
        state = lay.state_row(data.state, obs)
        reward = np.float32(self.team_reward(data.rewards))
        # What the last step would bootstrap from: every agent that was not terminated.
        going = [a for a in data.agents if not data.terminations[a]]
        next_obs = lay.obs_rows(going, data.next_observations)
        next_avail = lay.mask_rows(going, data.next_observations, data.infos)
        next_active = np.zeros(lay.n_agents, dtype=bool)
        for agent in going:
            next_active[lay.index[agent]] = True
        next_state = lay.state_row(data.next_state, next_obs)
        self._rows.append((obs, actions, avail, active, state, np.asarray(reward)))
        self._last = (next_obs, next_avail, next_active, next_state)

    def finish(self) -> Episode | None:
        """The episode so far (``None`` when it has no step); the builder starts afresh."""
        rows, last = self._rows, self._last
        self._rows, self._last = [], None
        if not rows or last is None:
            return None
        obs, actions, avail, active, state, reward = (np.stack(c) for c in zip(*rows, strict=True))
        next_obs, next_avail, next_active, next_state = last
        # A step bootstraps from the next step's active agents; the last one from ``last``.
        active_next = np.concatenate([active[1:], next_active[None]])
        terminal = np.logical_not(active_next.any(axis=1))
        held: np.ndarray = np.full(self.layout.n_agents, -1, dtype=np.int64)
        prev = [held]
        for t in range(len(rows)):  # an agent's last action holds while it is not active
            held = np.where(active[t], actions[t], held)
            prev.append(held)
        return Episode(
            obs=np.concatenate([obs, next_obs[None]]),
            actions=actions,
            prev_actions=np.stack(prev),
            avail=np.concatenate([avail, next_avail[None]]),
            active=np.concatenate([active, next_active[None]]),
            state=np.concatenate([state, next_state[None]]),
            reward=reward.astype(np.float32),
            terminal=terminal,
        )


class EpisodeBuffer:
    """The last ``capacity`` episodes (pymarl's ``ReplayBuffer``, episodes as units).

    Stored episodes are immutable, so a sample is a tuple of references: a snapshot the learner
    thread can read while acting goes on adding episodes.
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._episodes: list[Episode] = []
        self._next = 0

    def __len__(self) -> int:
        return len(self._episodes)

    def add(self, episode: Episode) -> None:
        """Store ``episode``, replacing the oldest one when full."""
        if len(self._episodes) < self.capacity:
            self._episodes.append(episode)
        else:
            self._episodes[self._next] = episode
        self._next = (self._next + 1) % self.capacity

    def snapshot(self) -> tuple[Episode, ...]:
        """The stored episodes, in storage order (references: they are immutable)."""
        return tuple(self._episodes)

    def sample(self, rng: np.random.Generator, size: int) -> tuple[Episode, ...]:
        """``size`` episodes, without replacement when the buffer holds that many."""
        n = len(self._episodes)
        picks = rng.choice(n, size=size, replace=n < size)
        return tuple(self._episodes[int(i)] for i in picks)


# -- batches (the learner's side) ---------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Batch:
    """A sample of episodes padded to the longest, as tensors (``B`` episodes, ``T`` steps).

    Attributes:
        obs: ``(B, T + 1, n_agents, obs_dim)``.
        actions: ``(B, T, n_agents)`` int64.
        prev_actions: ``(B, T + 1, n_agents)`` each agent's last action before each step
            (``-1``: none).
        avail: ``(B, T + 1, n_agents, n_actions)`` bool.
        active: ``(B, T + 1, n_agents)`` bool.
        state: ``(B, T + 1, state_dim)``.
        reward: ``(B, T)``.
        terminal: ``(B, T)`` float (1.0 where the target does not bootstrap).
        filled: ``(B, T)`` float (1.0 on real steps, 0.0 on padding).
    """

    obs: torch.Tensor
    actions: torch.Tensor
    prev_actions: torch.Tensor
    avail: torch.Tensor
    active: torch.Tensor
    state: torch.Tensor
    reward: torch.Tensor
    terminal: torch.Tensor
    filled: torch.Tensor


def collate(episodes: Sequence[Episode], device: torch.device) -> Batch:
    """Pad ``episodes`` to the longest and move them to ``device``."""
    first = episodes[0]
    b, t = len(episodes), max(e.steps for e in episodes)
    n, a = first.avail.shape[1], first.avail.shape[2]
    obs = np.zeros((b, t + 1, n, first.obs.shape[2]), np.float32)
    actions = np.zeros((b, t, n), np.int64)
    prev = np.full((b, t + 1, n), -1, np.int64)
    avail = np.ones((b, t + 1, n, a), bool)
    active = np.zeros((b, t + 1, n), bool)
    state = np.zeros((b, t + 1, first.state.shape[1]), np.float32)
    reward = np.zeros((b, t), np.float32)
    terminal = np.ones((b, t), np.float32)
    filled = np.zeros((b, t), np.float32)
    for i, e in enumerate(episodes):
        k = e.steps
        obs[i, : k + 1], actions[i, :k], avail[i, : k + 1] = e.obs, e.actions, e.avail
        prev[i, : k + 1] = e.prev_actions
        active[i, : k + 1], state[i, : k + 1] = e.active, e.state
        reward[i, :k], terminal[i, :k], filled[i, :k] = e.reward, e.terminal, 1.0

    def tensor(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x).to(device)

    return Batch(
        obs=tensor(obs),
        actions=tensor(actions),
        prev_actions=tensor(prev),
        avail=tensor(avail),
        active=tensor(active),
        state=tensor(state),
        reward=tensor(reward),
        terminal=tensor(terminal),
        filled=tensor(filled),
    )
