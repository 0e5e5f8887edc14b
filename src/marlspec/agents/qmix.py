"""QMIX (Rashid et al. 2018) as a marlspec agent: all learning in the agent, on torch.

One agent network, shared by every agent (its input carries the agent's id), picks actions from
each agent's own observation; a mixing network whose weights come from hypernetworks of the global
state combines the agents' Q-values into a team value ``Q_tot`` that is monotonic in each of them,
so the greedy joint action is every agent's greedy action. Training minimises the TD error of
``Q_tot`` on whole episodes sampled from a replay buffer, against target networks.

Where the updates run is one switch, ``QMIXConfig.learner`` (``marlspec.agents.qmix_learner``):
``sequential`` (inline: the update blocks the next action), ``async`` (a learner thread; acting
reads a double-buffered copy of the parameters), ``sync`` (a learner thread whose result is
published only in ``on_flush``: deterministic) or ``process`` (as ``async``, in a learner process
with the double buffer in shared memory: the update never holds acting's interpreter lock).
``import marlspec`` never imports this module; importing it without torch raises
:class:`TorchUnavailable` ("install marlspec[torch]").

The module reads top to bottom: the agent's construction, its acting path, the learning update,
then the event hooks that tie them to the trainer. The settings, with their sources, are in
``marlspec.agents.qmix_config``; the networks, the episode buffer and the learner placement in
their own sibling modules.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import weakref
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
from .qmix_errors import LearnerDied, LearnerFailed, QMIXInputError, TorchUnavailable

try:
    import torch
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

from .qmix_buffer import Episode, EpisodeBuffer, EpisodeBuilder, TeamLayout
from .qmix_learner import ActingParams, Learner, Placement
from .qmix_nets import acting_copy, numpy_forward
from .qmix_process import ProcessLearner
from .qmix_serve import LearnerStart
from .qmix_shared import SharedActingParams
from .qmix_update import QMIXUpdater

__all__ = [
    "DEMO_CONFIG",
    "QMIX",
    "LearnerDied",
    "LearnerFailed",
    "Placement",
    "QMIXConfig",
    "QMIXInputError",
    "QMIXUpdater",
    "TorchUnavailable",
    "make_async_demo",
    "make_process_demo",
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

    ``updater_class`` is what runs the updates (a subclass may change them; with the
    ``process`` placement it is imported by name in the learner process).
    """

    updater_class: type[QMIXUpdater] = QMIXUpdater

    def __init__(self, spec: EnvSpec, config: QMIXConfig | None = None) -> None:
        self.config = cfg = config or QMIXConfig()
        self.layout = TeamLayout(spec)
        self.placement = Placement(cfg.learner)
        self.deterministic = self.placement not in (Placement.ASYNC, Placement.PROCESS)
        """AG-7: ``sequential`` and ``sync`` act the same for the same seed; ``async`` and
        ``process`` do not (their actions depend on when each update is published)."""
        if self.placement is Placement.PROCESS and os.name != "posix":
            raise QMIXInputError("QMIXConfig.learner='process' needs a POSIX system; use 'async'")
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
        self._infos: Mapping[AgentId, Mapping[str, Any]] = {}
        self._build(cfg.seed if cfg.seed is not None else 0)
        self.threads = cfg.learner_threads or max(1, (os.cpu_count() or 2) - 1)
        self.learner: Learner[_Job] | ProcessLearner
        if self.placement is Placement.PROCESS:
            self.learner = ProcessLearner(
                self._shared_acting, self._learner_start, self._absorb, cfg.learner_nice
            )
        else:
            cuda = self.device.type == "cuda"
            self.learner = Learner(self.placement, self._update, self._publish, self.threads, cuda)

    def _build(self, seed: int) -> None:
        """Fresh networks and generators from ``seed`` (torch's global generator is left as is)."""
        lay, cfg = self.layout, self.config
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.updater = self.updater_class(
                cfg, self.input_dim, lay.n_agents, lay.n_actions, str(self.device)
            )
            if lay.state_dim is not None:
                self.updater.build_mixer(lay.state_dim)
        old = getattr(self, "acting", None)
        self.acting: ActingParams | SharedActingParams
        if isinstance(old, SharedActingParams):
            # one shared buffer per agent: a learner process may already be launched with it
            # (it has learned nothing yet: this rebuild happens only before the first step)
            old.load(acting_copy(self.updater.agent_net), 0)
        elif self.placement is Placement.PROCESS:
            self.acting = SharedActingParams.create(self.updater.agent_net)
            weakref.finalize(self, self.acting.close)
        else:
            self.acting = ActingParams(self.updater.agent_net)
        self.explore_rng = np.random.default_rng([seed, 1])
        self.sample_rng = np.random.default_rng([seed, 2])
        self._seed = seed
        self._reset_acting(None)

    @property
    def last_loss(self) -> float | None:
        """The loss of the newest update the agent knows of (``process``: as of the last
        fetch)."""
        return self.updater.last_loss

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

    def _update(self, job: _Job) -> None:
        """One update on the learner's networks (inline or on the learner thread)."""
        self.updater.update(job.episodes, job.episodes_seen)

    def _publish(self) -> None:
        self.acting.publish(self.updater.agent_net)

    def _shared_acting(self) -> SharedActingParams:
        acting = self.acting
        if not isinstance(acting, SharedActingParams):  # pragma: no cover - built together
            raise QMIXInputError("the process learner needs shared acting parameters")
        return acting

    def _learner_start(self) -> LearnerStart:
        """The ``process`` placement's snapshot: what the learner process starts from."""
        lay = self.layout
        start = LearnerStart(
            updater_class=type(self.updater),
            # the learner reads no team reward; a user's callable need not pickle
            config=dataclasses.replace(self.config, team_reward="sum"),
            dims=(self.input_dim, lay.n_agents, lay.n_actions),
            state_dim=lay.state_dim,
            device=str(self.device),
            learning_state=self.updater.learning_state(),
            episodes=self.buffer.snapshot(),
            layout=self._shared_acting().layout,
            threads=self.threads,
            seed=self._seed,
        )
        return start

    def _absorb(self, state: dict[str, Any]) -> None:
        self.updater.load_learning_state(state, self.layout.state_dim)

    def _request_update(self) -> None:
        """Sample a batch (on this thread: the sample is a snapshot) and hand it to the learner."""
        cfg = self.config
        starts = cfg.learning_starts if cfg.learning_starts is not None else cfg.batch_size
        if len(self.buffer) < max(1, starts):
            return
        if isinstance(self.learner, ProcessLearner):
            self.learner.submit(self.episodes_seen)  # it samples from its copy of the buffer
            return
        episodes = self.buffer.sample(self.sample_rng, cfg.batch_size)
        self.learner.submit(_Job(episodes, self.episodes_seen))

    # -- the trainer's events ---------------------------------------------------------------

    def on_train_start(self, data: TrainStart) -> None:
        if self.config.seed is None and data.seed is not None and self.t_env == 0:
            self._build(data.seed)  # nothing learned yet: take the run seed
        if isinstance(self.learner, ProcessLearner):
            self.learner.launch()  # it imports torch while the first episode fills the buffer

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
        if self.updater.mixer is None and self.layout.state_dim is not None:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(self._seed + 1)
                self.updater.build_mixer(self.layout.state_dim)
        self.buffer.add(episode)
        if isinstance(self.learner, ProcessLearner):
            self.learner.add_episode(episode)
        self.episodes_seen += 1
        if self.config.update_every_steps is None:
            self._request_update()

    def on_flush(self, data: Flush) -> None:
        self.learner.barrier()  # AG-5: every update this episode requested has run

    def on_train_end(self, data: TrainEnd) -> None:
        self.learner.close()  # AG-6: the learner thread (or process) is joined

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

    def _learning_is_here(self) -> None:
        """Wait for the learner; with ``process``, bring its learning state back here."""
        if isinstance(self.learner, ProcessLearner):
            self.learner.fetch()
        else:
            self.learner.wait()

    def parameter_hash(self) -> str:
        """SHA-256 of the learning networks' parameters (after waiting for the learner)."""
        self._learning_is_here()
        return self.updater.parameter_hash()

    def state_dict(self) -> dict[str, Any]:
        """What acting depends on (published parameters, exploration state, hidden states) and
        the learner's networks and optimiser. The replay buffer is not included."""
        self._learning_is_here()
        learner = self.updater.learning_state()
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
        """Restore what :meth:`state_dict` saved (a running learner process is stopped first; the
        next update starts one from the restored state)."""
        if isinstance(self.learner, ProcessLearner):
            self.learner.close()
        else:
            self.learner.wait()
        self.acting.load(state["acting"], state["version"])
        self.t_env, self.episodes_seen = state["t_env"], state["episodes_seen"]
        self.explore_rng.bit_generator.state = copy.deepcopy(state["explore_rng"])
        self.sample_rng.bit_generator.state = copy.deepcopy(state["sample_rng"])
        self._acting_episode = state["acting_episode"]
        self._hidden = np.array(state["hidden"], dtype=np.float32)
        self._last_action = np.array(state["last_action"], dtype=np.int64)
        self.explore = state["explore"]
        self.updater.load_learning_state(state["learner"], self.layout.state_dim)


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


def make_process_demo(spec: EnvSpec | None = None) -> QMIX:
    """The same agent with its learner in a process of its own (passes AG-4)."""
    return QMIX(spec or _demo_spec(), _demo(Placement.PROCESS))


def make_sequential_demo(spec: EnvSpec | None = None) -> QMIX:
    """The same agent with the sequential learner: its inline updates fail AG-4."""
    return QMIX(spec or _demo_spec(), _demo(Placement.SEQUENTIAL))


def _demo(placement: Placement) -> QMIXConfig:
    from dataclasses import replace

    return replace(DEMO_CONFIG, learner=placement.value)
