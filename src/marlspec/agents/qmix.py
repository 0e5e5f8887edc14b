"""QMIX (Rashid et al. 2018) as a marlspec agent: all learning in the agent, on torch.

One agent network, shared by every agent (its input carries the agent's id), picks actions from
each agent's own observation; a mixing network whose weights come from hypernetworks of the global
state combines the agents' Q-values into a team value ``Q_tot`` that is monotonic in each of them,
so the greedy joint action is every agent's greedy action. Training minimises the TD error of
``Q_tot`` on whole episodes sampled from a replay buffer, against target networks.

Where the updates run is one switch, ``QMIXConfig.learner`` (``marlspec.agents.qmix_learner``):
``sequential`` (inline: the update blocks the next action), ``async`` (a learner thread; acting
reads a double-buffered copy of the parameters) or ``sync`` (a learner thread whose result is
published only in ``on_flush``: deterministic). ``import marlspec`` never imports this module;
importing it without torch raises :class:`TorchUnavailable` ("install marlspec[torch]").

The module reads top to bottom: the agent's construction, its acting path, the learning update,
then the event hooks that tie them to the trainer. The settings, with their sources, are in
``marlspec.agents.qmix_config``; the networks, the episode buffer and the learner placement in
their own sibling modules.
"""

from __future__ import annotations

import copy
import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import (
    AgentId,
    EpisodeEnd,
    Flush,
    ResetData,
    StepData,
    TrainEnd,
    TrainStart,
)
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback

from .qmix_config import QMIXConfig, team_reward_of
from .qmix_errors import LearnerFailed, QMIXInputError, TorchUnavailable

try:
    import torch
    from torch.nn import functional
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

from .qmix_buffer import Episode, EpisodeBuffer, EpisodeBuilder, TeamLayout, collate
from .qmix_learner import ActingParams, Learner, Placement
from .qmix_nets import AdditiveMixer, AgentNetwork, QMixer, numpy_forward

__all__ = [
    "DEMO_CONFIG",
    "QMIX",
    "LearnerFailed",
    "Placement",
    "QMIXConfig",
    "QMIXInputError",
    "TorchUnavailable",
    "make_async_demo",
    "make_sequential_demo",
]


@dataclass(frozen=True, slots=True)
class _Job:
    """One requested update: its sampled episodes (a snapshot) and the episodes seen so far."""

    episodes: tuple[Episode, ...]
    episodes_seen: int


# -- the agent ------------------------------------------------------------------------------


class QMIX(Callback):
    """A QMIX agent for every id of one env (``Discrete`` actions of one size).

    Args:
        spec: the env's agent ids and spaces (what ``check-agent`` factories receive).
        config: the settings (:class:`QMIXConfig`).

    Raises:
        QMIXInputError: for an env QMIX cannot learn on (continuous or mixed-size actions).
    """

    def __init__(self, spec: EnvSpec, config: QMIXConfig | None = None) -> None:
        self.config = cfg = config or QMIXConfig()
        self.layout = TeamLayout(spec)
        self.placement = Placement(cfg.learner)
        self.deterministic = self.placement is not Placement.ASYNC
        """AG-7: ``sequential`` and ``sync`` act the same for the same seed; ``async`` does not
        (its actions depend on when each update is published)."""
        self.explore = True
        """Set ``False`` to act greedily (evaluation)."""
        if cfg.device.startswith("cuda") and not torch.cuda.is_available():
            raise QMIXInputError(f"QMIXConfig.device is {cfg.device!r} but no CUDA device is here")
        self.device = torch.device(cfg.device)
        if spec.has_state and spec.state_space is not None:
            from gymnasium import spaces

            self.layout.state_dim = int(spaces.flatdim(spec.state_space))
        elif not spec.has_state:
            self.layout.state_dim = self.layout.n_agents * self.layout.obs_dim
        self.input_dim = self.layout.obs_dim
        self.input_dim += self.layout.n_actions if cfg.obs_last_action else 0
        self.input_dim += self.layout.n_agents if cfg.obs_agent_id else 0
        self.builder = EpisodeBuilder(self.layout, team_reward_of(cfg))
        self.buffer = EpisodeBuffer(cfg.buffer_size)
        self.t_env = 0
        self.episodes_seen = 0
        self.last_loss: float | None = None
        self._infos: Mapping[AgentId, Mapping[str, Any]] = {}
        self._build(cfg.seed if cfg.seed is not None else 0)
        threads = cfg.learner_threads or max(1, (os.cpu_count() or 2) - 1)
        self.learner: Learner[_Job] = Learner(
            self.placement, self._update, self._publish, threads, self.device.type == "cuda"
        )

    def _build(self, seed: int) -> None:
        """Fresh networks and generators from ``seed`` (torch's global generator is left as is)."""
        lay, cfg = self.layout, self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.agent_net = AgentNetwork(
                self.input_dim, cfg.rnn_hidden_dim, lay.n_actions, cfg.agent_body
            ).to(self.device)
            self.mixer: QMixer | AdditiveMixer | None = None
            if lay.state_dim is not None:
                self._build_mixer(lay.state_dim)
        self.target_agent = copy.deepcopy(self.agent_net)
        self.acting = ActingParams(self.agent_net)
        self.explore_rng = np.random.default_rng([seed, 1])
        self.sample_rng = np.random.default_rng([seed, 2])
        self._seed = seed
        self._reset_acting(None)
        self._last_target_episode = 0

    def _build_mixer(self, state_dim: int) -> None:
        cfg = self.config
        if cfg.mixer == "qmix":
            self.mixer = QMixer(
                self.layout.n_agents, state_dim, cfg.mixing_embed_dim, cfg.hypernet_embed
            ).to(self.device)
        else:
            self.mixer = AdditiveMixer()
        self.target_mixer = copy.deepcopy(self.mixer)
        self.params = [*self.agent_net.parameters(), *self.mixer.parameters()]
        self.optimiser = torch.optim.RMSprop(
            self.params, lr=cfg.lr, alpha=cfg.optim_alpha, eps=cfg.optim_eps
        )

    # -- acting -----------------------------------------------------------------------------

    def epsilon(self) -> float:
        """The exploration rate now: linear from ``epsilon_start`` to ``epsilon_finish``."""
        cfg = self.config
        if not self.explore:
            return 0.0
        frac = min(1.0, self.t_env / max(1, cfg.epsilon_anneal_steps))
        return cfg.epsilon_start + frac * (cfg.epsilon_finish - cfg.epsilon_start)

    def _reset_acting(self, episode: int | None) -> None:
        self._acting_episode = episode
        self._hidden = np.zeros((self.layout.n_agents, self.config.rnn_hidden_dim), np.float32)
        self._last_action = np.full(self.layout.n_agents, -1, dtype=np.int64)

    def _inputs(self, obs: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        """The agent network's input ``(..., n_agents, input_dim)`` from observation rows and
        previous action indices (``-1``: none), the same on both the acting and learning side."""
        parts = [obs]
        if self.config.obs_last_action:
            hot = functional.one_hot(prev.clamp(min=0), self.layout.n_actions).to(obs.dtype)
            parts.append(hot * (prev >= 0).unsqueeze(-1).to(obs.dtype))
        if self.config.obs_agent_id:
            eye = torch.eye(self.layout.n_agents, dtype=obs.dtype, device=obs.device)
            parts.append(eye.expand(*obs.shape[:-1], self.layout.n_agents))
        return torch.cat(parts, dim=-1)

    def _numpy_inputs(self, obs: np.ndarray, prev: np.ndarray) -> np.ndarray:
        """:meth:`_inputs` for one step, in NumPy (the acting side)."""
        lay, parts = self.layout, [obs]
        if self.config.obs_last_action:
            hot = np.zeros((lay.n_agents, lay.n_actions), np.float32)
            seen = prev >= 0
            hot[np.flatnonzero(seen), prev[seen]] = 1.0
            parts.append(hot)
        if self.config.obs_agent_id:
            parts.append(np.eye(lay.n_agents, dtype=np.float32))
        return np.concatenate(parts, axis=1)

    def get_action(self, request: ActionRequest) -> dict[AgentId, int]:
        """Epsilon-greedy over each agent's allowed actions, from the published parameters."""
        lay = self.layout
        if request.step == 0 or request.episode != self._acting_episode:
            self._reset_acting(request.episode)
        unknown = [a for a in request.agents if a not in lay.index]
        if unknown:
            raise QMIXInputError(f"QMIX was built for {list(lay.agents)}; asked for {unknown}")
        obs = lay.obs_rows(request.agents, request.observations)
        masks = lay.mask_rows(request.agents, request.observations, request.infos)
        rows = [lay.index[a] for a in request.agents]
        inputs = self._numpy_inputs(obs, self._last_action)[rows]
        with self.acting.reading() as params:
            values, hidden = numpy_forward(
                params, self.config.agent_body, inputs, self._hidden[rows]
            )
        self._hidden[rows] = hidden
        eps = self.epsilon()
        actions = {}
        for k, agent in enumerate(request.agents):
            allowed = np.flatnonzero(masks[rows[k]])
            if self.explore_rng.random() < eps:
                index = int(allowed[self.explore_rng.integers(len(allowed))])
            else:
                index = int(allowed[np.argmax(values[k][allowed])])
            self._last_action[rows[k]] = index
            actions[agent] = lay.action_of(agent, index)
        return actions

    # -- learning (where the placement says: inline or on the learner thread) ----------------

    def _q_values(
        self, net: AgentNetwork, obs: torch.Tensor, prev: torch.Tensor, active: torch.Tensor
    ) -> torch.Tensor:
        """Unroll ``net`` over whole episodes: ``(B, T + 1, n_agents, n_actions)``.

        An agent's hidden state holds still while it is not active, as it does when acting.
        """
        b, steps, n = obs.shape[0], obs.shape[1], obs.shape[2]
        inputs = self._inputs(obs, prev)
        hidden = net.initial_hidden(b * n)
        out = []
        for t in range(steps):
            q, h = net(inputs[:, t].reshape(b * n, -1), hidden)
            hidden = torch.where(active[:, t].reshape(b * n, 1), h, hidden)
            out.append(q.view(b, n, -1))
        return torch.stack(out, dim=1)

    def _update(self, job: _Job) -> None:
        """One QMIX update on a sampled batch of episodes (pymarl's ``QLearner.train``)."""
        cfg, mixer = self.config, self.mixer
        if mixer is None:  # pragma: no cover - built before the first request
            raise QMIXInputError("QMIX's mixer is built from the first state; none was seen")
        batch = collate(job.episodes, self.device)

        # 1. The learning network's Q-values; those of the actions taken, per agent.
        q = self._q_values(self.agent_net, batch.obs, batch.prev_actions, batch.active)
        chosen = q[:, :-1].gather(3, batch.actions.unsqueeze(3)).squeeze(3)
        chosen = chosen * batch.active[:, :-1]

        # 2. The targets: each next step's best allowed action, valued by the target networks.
        with torch.no_grad():
            target_q = self._q_values(
                self.target_agent, batch.obs, batch.prev_actions, batch.active
            )[:, 1:]
            allowed = batch.avail[:, 1:]
            if cfg.double_q:
                best = q[:, 1:].detach().masked_fill(~allowed, -torch.inf).argmax(3, keepdim=True)
                target_max = target_q.gather(3, best).squeeze(3)
            else:
                target_max = target_q.masked_fill(~allowed, -torch.inf).max(3).values
            target_max = target_max * batch.active[:, 1:]
            target_tot = self.target_mixer(target_max, batch.state[:, 1:])
            y = batch.reward + cfg.gamma * (1.0 - batch.terminal) * target_tot

        # 3. The TD error of Q_tot, on the real (unpadded) steps.
        q_tot = mixer(chosen, batch.state[:, :-1])
        td = (q_tot - y) * batch.filled
        loss = (td**2).sum() / batch.filled.sum()

        # 4. One RMSprop step with the gradient norm clipped.
        self.optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, cfg.grad_norm_clip)
        self.optimiser.step()

        # 5. The target networks follow every ``target_update_interval`` episodes.
        if job.episodes_seen - self._last_target_episode >= cfg.target_update_interval:
            self.target_agent.load_state_dict(self.agent_net.state_dict())
            self.target_mixer.load_state_dict(mixer.state_dict())
            self._last_target_episode = job.episodes_seen
        self.last_loss = float(loss.detach())

    def _publish(self) -> None:
        self.acting.publish(self.agent_net)

    def _request_update(self) -> None:
        """Sample a batch (on this thread: the sample is a snapshot) and hand it to the learner."""
        cfg = self.config
        starts = cfg.learning_starts if cfg.learning_starts is not None else cfg.batch_size
        if len(self.buffer) < max(1, starts):
            return
        episodes = self.buffer.sample(self.sample_rng, cfg.batch_size)
        self.learner.submit(_Job(episodes, self.episodes_seen))

    # -- the trainer's events ---------------------------------------------------------------

    def on_train_start(self, data: TrainStart) -> None:
        if self.config.seed is None and data.seed is not None and self.t_env == 0:
            self._build(data.seed)  # nothing learned yet: take the run seed

    def on_reset(self, data: ResetData) -> None:
        self.learner.check()
        self.builder.finish()
        self._infos = data.infos

    def after_step(self, data: StepData) -> None:
        self.learner.check()
        self.builder.add(data, self._infos)
        self._infos = data.infos
        self.t_env += 1
        every = self.config.update_every_steps
        if every is not None and self.t_env % every == 0:
            self._request_update()

    def on_episode_end(self, data: EpisodeEnd) -> None:
        episode = self.builder.finish()
        if episode is None:
            return
        if self.mixer is None and self.layout.state_dim is not None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self._seed + 1)
                self._build_mixer(self.layout.state_dim)
        self.buffer.add(episode)
        self.episodes_seen += 1
        if self.config.update_every_steps is None:
            self._request_update()

    def on_flush(self, data: Flush) -> None:
        self.learner.barrier()  # AG-5: every update this episode requested has run

    def on_train_end(self, data: TrainEnd) -> None:
        self.learner.close()  # AG-6: the learner thread is joined

    def pending_work(self) -> int:
        """Updates requested and not yet done (AG-5: 0 when ``on_flush`` returns)."""
        return self.learner.pending()

    # -- inspection and checkpoints ---------------------------------------------------------

    @property
    def version(self) -> int:
        """How many times new parameters reached acting."""
        return self.acting.version

    @property
    def updates(self) -> int:
        """Updates completed."""
        return self.learner.done

    def parameter_hash(self) -> str:
        """SHA-256 of the learning networks' parameters (after waiting for the learner)."""
        self.learner.wait()
        digest = hashlib.sha256()
        nets = [self.agent_net, *([self.mixer] if self.mixer is not None else [])]
        for net in nets:
            for name, tensor in net.state_dict().items():
                digest.update(name.encode())
                digest.update(tensor.detach().cpu().numpy().tobytes())
        return digest.hexdigest()

    def state_dict(self) -> dict[str, Any]:
        """What acting depends on (published parameters, exploration state, hidden states) and
        the learner's networks and optimiser. The replay buffer is not included."""
        self.learner.wait()
        learner: dict[str, Any] = {"agent": copy.deepcopy(self.agent_net.state_dict())}
        if self.mixer is not None:
            learner["mixer"] = copy.deepcopy(self.mixer.state_dict())
            learner["target_mixer"] = copy.deepcopy(self.target_mixer.state_dict())
            learner["optimiser"] = copy.deepcopy(self.optimiser.state_dict())
        learner["target_agent"] = copy.deepcopy(self.target_agent.state_dict())
        return {
            "acting": self.acting.state(),
            "version": self.acting.version,
            "t_env": self.t_env,
            "episodes_seen": self.episodes_seen,
            "explore_rng": copy.deepcopy(self.explore_rng.bit_generator.state),
            "sample_rng": copy.deepcopy(self.sample_rng.bit_generator.state),
            "acting_episode": self._acting_episode,
            "hidden": self._hidden.copy(),
            "last_action": self._last_action.copy(),
            "explore": self.explore,
            "learner": learner,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.learner.wait()
        self.acting.load(state["acting"], state["version"])
        self.t_env, self.episodes_seen = state["t_env"], state["episodes_seen"]
        self.explore_rng.bit_generator.state = copy.deepcopy(state["explore_rng"])
        self.sample_rng.bit_generator.state = copy.deepcopy(state["sample_rng"])
        self._acting_episode = state["acting_episode"]
        self._hidden = np.array(state["hidden"], dtype=np.float32)
        self._last_action = np.array(state["last_action"], dtype=np.int64)
        self.explore = state["explore"]
        learner = state["learner"]
        self.agent_net.load_state_dict(learner["agent"])
        self.target_agent.load_state_dict(learner["target_agent"])
        if "mixer" in learner:
            if self.mixer is None and self.layout.state_dim is not None:
                self._build_mixer(self.layout.state_dim)
            if self.mixer is not None:
                self.mixer.load_state_dict(learner["mixer"])
                self.target_mixer.load_state_dict(learner["target_mixer"])
                self.optimiser.load_state_dict(learner["optimiser"])


# -- demo factories for marlspec check-agent ------------------------------------------------

DEMO_CONFIG = QMIXConfig(
    rnn_hidden_dim=256,
    batch_size=32,
    learning_starts=1,
    update_every_steps=4,
    epsilon_anneal_steps=200,
)
"""The gate's demo: real update cost (a GRU of 256 units unrolled over 32 sampled 20-step
episodes: 125 to 210 ms per update on one core of the 2-core CI machine, measured at load 2,
against the default 50 ms budget of AG-4), one update every 4 transitions, from the first stored
episode on."""


def _demo_spec() -> EnvSpec:
    from marlspec.envs.references import MaskedGrid

    env = MaskedGrid()
    agents = tuple(env.possible_agents)
    return EnvSpec(
        agents,
        {a: env.observation_space(a) for a in agents},
        {a: env.action_space(a) for a in agents},
    )


def make_async_demo(spec: EnvSpec | None = None) -> QMIX:
    """An agent factory for ``marlspec check-agent``: QMIX with the async learner (passes AG-4).

    Called with the env's ``EnvSpec`` (or with none: then for ``MaskedGrid``)."""
    return QMIX(spec or _demo_spec(), _demo(Placement.ASYNC))


def make_sequential_demo(spec: EnvSpec | None = None) -> QMIX:
    """The same agent with the sequential learner: its inline updates fail AG-4."""
    return QMIX(spec or _demo_spec(), _demo(Placement.SEQUENTIAL))


def _demo(placement: Placement) -> QMIXConfig:
    from dataclasses import replace

    return replace(DEMO_CONFIG, learner=placement.value)
