"""QMIX's learning side: the networks, their optimiser and one update (pymarl's ``QLearner``).

A :class:`QMIXUpdater` holds everything an update touches and nothing acting needs, so the same
object runs inline (``sequential``), on a learner thread (``async``, ``sync``) or in a learner
process (``process``: :mod:`marlspec.agents.qmix_serve` rebuilds it there from
:meth:`QMIXUpdater.learning_state`).
"""

from __future__ import annotations

import copy
import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

from .qmix_buffer import Episode, collate
from .qmix_config import QMIXConfig
from .qmix_errors import QMIXInputError, TorchUnavailable
from .qmix_nets import AdditiveMixer, AgentNetwork, QMixer

try:
    import torch
    from torch.nn import functional
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

__all__ = ["QMIXUpdater"]


class QMIXUpdater:
    """The learning networks, the targets, the optimiser and :meth:`update`.

    Args:
        config: the settings (only the learning ones are read).
        input_dim: length of one agent's input vector.
        n_agents: agents in the team (rows of a step).
        n_actions: actions per agent.
        device: where the networks live.

    The agent network is built here (it consumes torch's global generator: callers seed it);
    the mixer by :meth:`build_mixer` once the state's size is known.
    """

    def __init__(
        self, config: QMIXConfig, input_dim: int, n_agents: int, n_actions: int, device: str
    ) -> None:
        self.config = config
        self.n_agents, self.n_actions = n_agents, n_actions
        self.device = torch.device(device)
        self.agent_net = AgentNetwork(
            input_dim, config.rnn_hidden_dim, n_actions, config.agent_body
        ).to(self.device)
        self.target_agent = copy.deepcopy(self.agent_net)
        self.mixer: QMixer | AdditiveMixer | None = None
        self.target_mixer: QMixer | AdditiveMixer | None = None
        self.optimiser: torch.optim.RMSprop | None = None
        self.last_target_episode = 0
        self.last_loss: float | None = None

    def build_mixer(self, state_dim: int) -> None:
        """The mixer (and its target and the optimiser) for states of ``state_dim`` values."""
        cfg = self.config
        mixer: QMixer | AdditiveMixer
        if cfg.mixer == "qmix":
            mixer = QMixer(self.n_agents, state_dim, cfg.mixing_embed_dim, cfg.hypernet_embed).to(
                self.device
            )
        else:
            mixer = AdditiveMixer()
        self.mixer, self.target_mixer = mixer, copy.deepcopy(mixer)
        self.optimiser = torch.optim.RMSprop(
            self.parameters(), lr=cfg.lr, alpha=cfg.optim_alpha, eps=cfg.optim_eps
        )

    def parameters(self) -> list[torch.nn.Parameter]:
        """The parameters the optimiser trains."""
        mixer = [] if self.mixer is None else list(self.mixer.parameters())
        return [*self.agent_net.parameters(), *mixer]

    # -- one update ---------------------------------------------------------------------------

    def inputs(self, obs: torch.Tensor, prev: torch.Tensor) -> torch.Tensor:
        """The agent network's input ``(..., n_agents, input_dim)`` from observation rows and
        previous action indices (``-1``: none); acting builds the same in NumPy."""
        parts = [obs]
        if self.config.obs_last_action:
            hot = functional.one_hot(prev.clamp(min=0), self.n_actions).to(obs.dtype)
            parts.append(hot * (prev >= 0).unsqueeze(-1).to(obs.dtype))
        if self.config.obs_agent_id:
            eye = torch.eye(self.n_agents, dtype=obs.dtype, device=obs.device)
            parts.append(eye.expand(*obs.shape[:-1], self.n_agents))
        return torch.cat(parts, dim=-1)

    def q_values(
        self, net: AgentNetwork, obs: torch.Tensor, prev: torch.Tensor, active: torch.Tensor
    ) -> torch.Tensor:
        """Unroll ``net`` over whole episodes: ``(B, T + 1, n_agents, n_actions)``.

        An agent's hidden state holds still while it is not active, as it does when acting.
        """
        b, steps, n = obs.shape[0], obs.shape[1], obs.shape[2]
        inputs = self.inputs(obs, prev)
        hidden = net.initial_hidden(b * n)
        out = []
        for t in range(steps):
            q, h = net(inputs[:, t].reshape(b * n, -1), hidden)
            hidden = torch.where(active[:, t].reshape(b * n, 1), h, hidden)
            out.append(q.view(b, n, -1))
        return torch.stack(out, dim=1)

    def update(self, episodes: Sequence[Episode], episodes_seen: int) -> None:
        """One QMIX update on a sampled batch of episodes (pymarl's ``QLearner.train``)."""
        cfg, mixer, target_mixer = self.config, self.mixer, self.target_mixer
        if mixer is None or target_mixer is None or self.optimiser is None:
            raise QMIXInputError("QMIX's mixer is built from the first state; none was seen")
        batch = collate(episodes, self.device)

        # 1. The learning network's Q-values; those of the actions taken, per agent.
        q = self.q_values(self.agent_net, batch.obs, batch.prev_actions, batch.active)
        chosen = q[:, :-1].gather(3, batch.actions.unsqueeze(3)).squeeze(3)
        chosen = chosen * batch.active[:, :-1]

        # 2. The targets: each next step's best allowed action, valued by the target networks.
        with torch.no_grad():
            target_q = self.q_values(
                self.target_agent, batch.obs, batch.prev_actions, batch.active
            )[:, 1:]
            allowed = batch.avail[:, 1:]
            if cfg.double_q:
                best = q[:, 1:].detach().masked_fill(~allowed, -torch.inf).argmax(3, keepdim=True)
                target_max = target_q.gather(3, best).squeeze(3)
            else:
                target_max = target_q.masked_fill(~allowed, -torch.inf).max(3).values
            target_max = target_max * batch.active[:, 1:]
            target_tot = target_mixer(target_max, batch.state[:, 1:])
            y = batch.reward + cfg.gamma * (1.0 - batch.terminal) * target_tot

        # 3. The TD error of Q_tot, on the real (unpadded) steps.
        q_tot = mixer(chosen, batch.state[:, :-1])
        td = (q_tot - y) * batch.filled
        loss = (td**2).sum() / batch.filled.sum()

        # 4. One RMSprop step with the gradient norm clipped.
        self.optimiser.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.parameters(), cfg.grad_norm_clip)
        self.optimiser.step()

        # 5. The target networks follow every ``target_update_interval`` episodes.
        if episodes_seen - self.last_target_episode >= cfg.target_update_interval:
            self.target_agent.load_state_dict(self.agent_net.state_dict())
            target_mixer.load_state_dict(mixer.state_dict())
            self.last_target_episode = episodes_seen
        self.last_loss = float(loss.detach())

    # -- state ----------------------------------------------------------------------------

    def parameter_hash(self) -> str:
        """SHA-256 of the learning networks' parameters."""
        digest = hashlib.sha256()
        nets = [self.agent_net, *([self.mixer] if self.mixer is not None else [])]
        for net in nets:
            for name, tensor in net.state_dict().items():
                digest.update(name.encode())
                digest.update(tensor.detach().cpu().numpy().tobytes())
        return digest.hexdigest()

    def learning_state(self) -> dict[str, Any]:
        """Copies of the networks', targets' and optimiser's state (CPU tensors)."""
        state: dict[str, Any] = {
            "agent": _cpu(self.agent_net.state_dict()),
            "target_agent": _cpu(self.target_agent.state_dict()),
            "last_target_episode": self.last_target_episode,
            "last_loss": self.last_loss,
        }
        if self.mixer is not None and self.target_mixer is not None and self.optimiser:
            state["mixer"] = _cpu(self.mixer.state_dict())
            state["target_mixer"] = _cpu(self.target_mixer.state_dict())
            state["optimiser"] = copy.deepcopy(self.optimiser.state_dict())
        return state

    def load_learning_state(self, state: Mapping[str, Any], state_dim: int | None) -> None:
        """Restore what :meth:`learning_state` saved (building the mixer when it is missing)."""
        self.agent_net.load_state_dict(state["agent"])
        self.target_agent.load_state_dict(state["target_agent"])
        self.last_target_episode = int(state.get("last_target_episode", 0))
        self.last_loss = state.get("last_loss")
        if "mixer" not in state:
            return
        if self.mixer is None and state_dim is not None:
            self.build_mixer(state_dim)
        if self.mixer is not None and self.target_mixer is not None and self.optimiser:
            self.mixer.load_state_dict(state["mixer"])
            self.target_mixer.load_state_dict(state["target_mixer"])
            self.optimiser.load_state_dict(state["optimiser"])


def _cpu(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {name: tensor.detach().cpu().clone() for name, tensor in state.items()}
