"""QMIX's networks: the shared agent network and the two mixers (monotonic QMIX, additive VDN).

After Rashid et al. 2018, "QMIX: Monotonic Value Function Factorisation for Deep Multi-Agent
Reinforcement Learning" (section 4), and pymarl's ``modules/agents/rnn_agent.py`` and
``modules/mixers/qmix.py``.
"""

from __future__ import annotations

from .qmix_errors import TorchUnavailable

try:
    import torch
    from torch import nn
    from torch.nn import functional
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

import numpy as np

__all__ = ["AdditiveMixer", "AgentNetwork", "QMixer", "acting_copy", "numpy_forward"]


class AgentNetwork(nn.Module):
    """One network shared by every agent: input -> fc -> GRU cell (or fc) -> one Q per action.

    The input is the agent's flattened observation, its previous action (one-hot) and its id
    (one-hot), so one set of weights serves every agent (pymarl's ``rnn_agent``).

    Args:
        input_dim: length of one agent's input vector.
        hidden_dim: width of the hidden layer (pymarl ``rnn_hidden_dim`` 64).
        n_actions: the number of discrete actions.
        body: ``"gru"`` (a recurrent cell, pymarl's default) or ``"mlp"`` (feed-forward).
    """

    def __init__(self, input_dim: int, hidden_dim: int, n_actions: int, body: str) -> None:
        super().__init__()
        self.hidden_dim = hidden_dim
        self.body = body
        self.fc1 = nn.Linear(input_dim, hidden_dim)
        self.rnn: nn.GRUCell | nn.Linear = (
            nn.GRUCell(hidden_dim, hidden_dim)
            if body == "gru"
            else nn.Linear(hidden_dim, hidden_dim)
        )
        self.fc2 = nn.Linear(hidden_dim, n_actions)

    def initial_hidden(self, rows: int) -> torch.Tensor:
        """Zeros, one hidden vector per row (an MLP body ignores it)."""
        return torch.zeros(rows, self.hidden_dim, device=self.fc1.weight.device)

    def forward(
        self, inputs: torch.Tensor, hidden: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Q-values ``(rows, n_actions)`` and the next hidden state ``(rows, hidden_dim)``."""
        x = functional.relu(self.fc1(inputs))
        if isinstance(self.rnn, nn.GRUCell):
            h = self.rnn(x, hidden)
        else:
            h = functional.relu(self.rnn(x))
        q: torch.Tensor = self.fc2(h)
        return q, h


def _sigmoid(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = 1.0 / (1.0 + np.exp(-x))
    return out


def acting_copy(net: nn.Module, into: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """``net``'s parameters as NumPy arrays for :func:`numpy_forward`, weight matrices transposed
    to ``(in, out)`` (contiguous, so one step's product is a cheap ``einsum``); copied into the
    arrays of ``into`` when given."""
    out = {} if into is None else into
    with torch.no_grad():
        for name, tensor in net.state_dict().items():
            array = tensor.detach().cpu().numpy()
            array = array.T if array.ndim == 2 else array
            if into is None:
                out[name] = np.ascontiguousarray(array, dtype=np.float32)
            else:
                np.copyto(out[name], array)
    return out


def _dense(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    # einsum, not matmul: it never hands a small product to a multithreaded BLAS, whose threads
    # cost milliseconds per call on a loaded machine (measured: 0.08 ms against 0.2 to 1.4 ms).
    out: np.ndarray = np.einsum("ij,jk->ik", x, weight) + bias
    return out


def numpy_forward(
    params: dict[str, np.ndarray], body: str, inputs: np.ndarray, hidden: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`AgentNetwork.forward` on an :func:`acting_copy` of its parameters (the acting side).

    Small NumPy operations keep the interpreter lock, while each torch operation releases and
    retakes it: with a learner thread busy in torch, every retake can wait a switch interval
    (5 ms), so acting in torch costs tens of ms per step and acting in NumPy microseconds.
    """
    x = np.maximum(_dense(inputs, params["fc1.weight"], params["fc1.bias"]), 0.0)
    if body == "gru":
        gi = _dense(x, params["rnn.weight_ih"], params["rnn.bias_ih"])
        gh = _dense(hidden, params["rnn.weight_hh"], params["rnn.bias_hh"])
        i_r, i_z, i_n = np.split(gi, 3, axis=1)
        h_r, h_z, h_n = np.split(gh, 3, axis=1)
        r, z = _sigmoid(i_r + h_r), _sigmoid(i_z + h_z)
        n = np.tanh(i_n + r * h_n)
        h = (1.0 - z) * n + z * hidden
    else:
        h = np.maximum(_dense(x, params["rnn.weight"], params["rnn.bias"]), 0.0)
    q = _dense(h, params["fc2.weight"], params["fc2.bias"])
    return q, h


class QMixer(nn.Module):
    """Mixes the agents' chosen Q-values into ``Q_tot``, monotonic in each of them.

    Hypernetworks read the global state and produce the mixing weights; their absolute value makes
    the weights non-negative, so ``dQ_tot/dQ_a >= 0`` (QMIX's monotonicity constraint). The
    biases are unconstrained; the last one is a small state-value network (paper, section 4).

    Args:
        n_agents: how many Q-values are mixed.
        state_dim: length of the global state.
        embed_dim: width of the mixing layer (pymarl ``mixing_embed_dim`` 32).
        hypernet_embed: hidden width of the two-layer weight hypernetworks (pymarl 64).
    """

    def __init__(self, n_agents: int, state_dim: int, embed_dim: int, hypernet_embed: int) -> None:
        super().__init__()
        self.n_agents, self.embed_dim = n_agents, embed_dim
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_dim, hypernet_embed),
            nn.ReLU(),
            nn.Linear(hypernet_embed, embed_dim * n_agents),
        )
        self.hyper_w2 = nn.Sequential(
            nn.Linear(state_dim, hypernet_embed), nn.ReLU(), nn.Linear(hypernet_embed, embed_dim)
        )
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.hyper_b2 = nn.Sequential(
            nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1)
        )

    def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``Q_tot`` of shape ``(batch, time)`` from ``q`` ``(batch, time, n_agents)`` and
        ``state`` ``(batch, time, state_dim)``."""
        batch, time = q.shape[0], q.shape[1]
        s = state.reshape(batch * time, -1)
        qs = q.reshape(batch * time, 1, self.n_agents)
        w1 = torch.abs(self.hyper_w1(s)).view(-1, self.n_agents, self.embed_dim)
        b1 = self.hyper_b1(s).view(-1, 1, self.embed_dim)
        hidden = functional.elu(torch.bmm(qs, w1) + b1)
        w2 = torch.abs(self.hyper_w2(s)).view(-1, self.embed_dim, 1)
        b2 = self.hyper_b2(s).view(-1, 1, 1)
        q_tot: torch.Tensor = (torch.bmm(hidden, w2) + b2).view(batch, time)
        return q_tot


class AdditiveMixer(nn.Module):
    """``Q_tot`` as the plain sum of the agents' Q-values (VDN, Sunehag et al. 2018).

    The control in the two-step game: it cannot represent a team payoff that is not additive.
    """

    def forward(self, q: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """``Q_tot`` ``(batch, time)``; the state is ignored."""
        q_tot: torch.Tensor = q.sum(dim=2)
        return q_tot
