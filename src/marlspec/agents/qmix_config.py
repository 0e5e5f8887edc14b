"""QMIX's settings: one frozen dataclass, each default with its source.

Importable without torch (nothing here needs it).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from marlspec.contracts.records import AgentId

__all__ = ["QMIXConfig", "team_reward_of"]


@dataclass(frozen=True)
class QMIXConfig:
    """QMIX's settings. Defaults follow the QMIX paper (Rashid et al. 2018, appendix C) and
    pymarl's ``src/config/algs/qmix.yaml`` with ``default.yaml``, as noted per field."""

    learner: str = "async"
    """Where updates run: ``"sequential"``, ``"async"``, ``"sync"`` or ``"process"`` (see
    ``marlspec.agents.qmix_learner``)."""
    mixer: str = "qmix"
    """``"qmix"`` (monotonic hypernetwork mixer) or ``"vdn"`` (a plain sum, the control)."""
    agent_body: str = "gru"
    """``"gru"`` (pymarl's ``rnn`` agent) or ``"mlp"``."""
    rnn_hidden_dim: int = 64
    """Hidden width of the agent network (pymarl ``rnn_hidden_dim: 64``)."""
    mixing_embed_dim: int = 32
    """Width of the mixing layer (paper appendix C; pymarl ``mixing_embed_dim: 32``)."""
    hypernet_embed: int = 64
    """Hidden width of the weight hypernetworks (pymarl ``hypernet_embed: 64``,
    ``hypernet_layers: 2``)."""
    lr: float = 5e-4
    """RMSprop learning rate (paper appendix C; pymarl ``lr: 0.0005``)."""
    optim_alpha: float = 0.99
    """RMSprop smoothing constant (pymarl ``optim_alpha: 0.99``)."""
    optim_eps: float = 1e-5
    """RMSprop epsilon (pymarl ``optim_eps: 0.00001``)."""
    gamma: float = 0.99
    """Discount (paper appendix C; pymarl ``gamma: 0.99``)."""
    grad_norm_clip: float = 10.0
    """Gradient norm clipping (pymarl ``grad_norm_clip: 10``)."""
    batch_size: int = 32
    """Episodes per update (paper appendix C; pymarl ``batch_size: 32``)."""
    buffer_size: int = 5000
    """Episodes the replay buffer keeps (paper appendix C; pymarl ``buffer_size: 5000``)."""
    learning_starts: int | None = None
    """Episodes stored before the first update; ``None``: ``batch_size`` (pymarl waits until the
    buffer can sample a batch). With fewer than ``batch_size`` stored, batches are drawn with
    replacement."""
    update_every_steps: int | None = None
    """``None``: one update per finished episode, in ``on_episode_end`` (pymarl's episode
    runner). An int ``k``: one update every ``k`` transitions, requested in ``after_step``, on
    the action path (the placement of the paper's Fig. 2 experiment)."""
    target_update_interval: int = 200
    """Episodes between target network updates (paper appendix C; pymarl
    ``target_update_interval: 200``)."""
    epsilon_start: float = 1.0
    """Initial exploration rate (paper appendix C; pymarl ``epsilon_start: 1.0``)."""
    epsilon_finish: float = 0.05
    """Final exploration rate (paper appendix C; pymarl ``epsilon_finish: 0.05``)."""
    epsilon_anneal_steps: int = 50_000
    """Transitions over which epsilon falls linearly (paper appendix C; pymarl
    ``epsilon_anneal_time: 50000``)."""
    double_q: bool = True
    """Double-Q targets: the learning network picks the next action, the target network values
    it (pymarl ``double_q: True``)."""
    obs_last_action: bool = True
    """Add the agent's previous action (one-hot) to its input (pymarl ``obs_last_action``)."""
    obs_agent_id: bool = True
    """Add the agent's id (one-hot) to its input (pymarl ``obs_agent_id``)."""
    team_reward: str | Callable[[Mapping[AgentId, float]], float] = "sum"
    """The team reward of a step from the per-agent rewards: ``"sum"``, ``"mean"`` or a
    callable (QMIX learns one team reward; PettingZoo envs give one per agent)."""
    seed: int | None = None
    """Seed of the networks and of exploration; ``None``: the run seed (``TrainStart.seed``)."""
    device: str = "cpu"
    """Where the learner's networks live (``"cuda"`` runs updates on their own stream)."""
    learner_threads: int | None = None
    """The learner thread's (or process's) cap on torch intra-op threads; ``None``: all cores
    but one."""
    learner_nice: int = 10
    """``process`` only: how much the learner process lowers its scheduling priority
    (``os.nice``), so that when the cores are busy the acting thread gets one back at once
    instead of waiting out the learner's time slice (marlspec, measured on 2 shared cores at
    load 7 to 8: ``get_action`` p99 while updating 1.1 ms at 10 against 8.7 ms at 0, with as
    many updates per second). It only matters under contention; 0 keeps the agent's priority."""

    def __post_init__(self) -> None:
        choices = {
            "learner": ("sequential", "async", "sync", "process"),
            "mixer": ("qmix", "vdn"),
            "agent_body": ("gru", "mlp"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"QMIXConfig.{name} must be one of {allowed}")
        if not (callable(self.team_reward) or self.team_reward in ("sum", "mean")):
            raise ValueError("QMIXConfig.team_reward must be 'sum', 'mean' or a callable")
        for name in ("batch_size", "buffer_size", "target_update_interval", "rnn_hidden_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"QMIXConfig.{name} must be at least 1")
        if not 0 <= self.learner_nice <= 19:
            raise ValueError("QMIXConfig.learner_nice must be between 0 and 19")
        if self.update_every_steps is not None and self.update_every_steps < 1:
            raise ValueError("QMIXConfig.update_every_steps must be None or at least 1")


def team_reward_of(config: QMIXConfig) -> Callable[[Mapping[AgentId, float]], float]:
    """The function that turns one step's per-agent rewards into the team reward."""
    if callable(config.team_reward):
        return config.team_reward
    if config.team_reward == "mean":
        return lambda r: float(np.mean(list(r.values()))) if r else 0.0
    return lambda r: float(sum(r.values()))
