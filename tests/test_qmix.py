"""QMIX: the known result of the paper's two-step game, determinism, the learner switch."""

from __future__ import annotations

import dataclasses

import pytest

pytest.importorskip("torch")

import numpy as np
import torch

from marlspec import EnvSpec, Trainer
from marlspec.agents.qmix import QMIX, LearnerFailed, QMIXConfig
from marlspec.agents.qmix_nets import AgentNetwork, acting_copy, numpy_forward
from marlspec.envs.matrix_game import TwoStepGame
from marlspec.envs.rendezvous import RendezvousEnv

pytestmark = pytest.mark.timeout(240)


def spec_of(env) -> EnvSpec:
    agents = tuple(env.possible_agents)
    return EnvSpec(
        agents,
        {a: env.observation_space(a) for a in agents},
        {a: env.action_space(a) for a in agents},
        has_state=callable(getattr(env, "state", None)),
        state_space=getattr(env, "state_space", None),
    )


# The two-step game with full exploration (epsilon 1 throughout, as in the paper's section 6.1):
# small MLP agent nets, a target update every 10 episodes and lr 5e-3 so that 400 episodes (800
# transitions, 369 updates of 32 episodes) settle the values. Seed 0; also checked with seeds 1
# and 2 when this was written (QMIX 8 on each).
MATRIX = QMIXConfig(
    learner="sync",
    agent_body="mlp",
    rnn_hidden_dim=32,
    obs_last_action=False,
    epsilon_start=1.0,
    epsilon_finish=1.0,
    lr=5e-3,
    target_update_interval=10,
    team_reward="mean",
    seed=0,
)
MATRIX_EPISODES = 400


def greedy_return(mixer: str) -> float:
    agent = QMIX(spec_of(TwoStepGame()), dataclasses.replace(MATRIX, mixer=mixer))
    with Trainer(TwoStepGame, agent) as trainer:
        trainer.run(episodes=MATRIX_EPISODES, seed=0)
    agent.explore = False
    with Trainer(TwoStepGame, agent) as trainer:
        summary = trainer.run(episodes=1, seed=0)
    returns = set(summary.returns[0].values())
    assert len(returns) == 1  # a common reward
    return returns.pop()


def test_qmix_learns_the_optimal_joint_return_8_of_the_two_step_game():
    assert greedy_return("qmix") == 8.0


def test_an_additive_mixer_settles_on_7_in_the_two_step_game():
    assert greedy_return("vdn") == 7.0


# -- determinism and the learner switch ------------------------------------------------------

SMALL = QMIXConfig(
    rnn_hidden_dim=16,
    mixing_embed_dim=8,
    hypernet_embed=16,
    batch_size=4,
    learning_starts=1,
    update_every_steps=5,
    epsilon_anneal_steps=100,
)


def train(learner: str, seed: int = 3, episodes: int = 3, **changes) -> QMIX:
    env = RendezvousEnv(max_cycles=10)
    agent = QMIX(spec_of(env), dataclasses.replace(SMALL, learner=learner, **changes))
    with Trainer(lambda: RendezvousEnv(max_cycles=10), agent) as trainer:
        trainer.run(episodes=episodes, seed=seed)
    return agent


@pytest.mark.parametrize("learner", ["sync", "sequential"])
def test_the_deterministic_learners_give_the_same_parameters_for_the_same_seed(learner):
    first, second = train(learner), train(learner)
    assert first.updates > 0
    assert first.parameter_hash() == second.parameter_hash()
    assert train(learner, seed=4).parameter_hash() != first.parameter_hash()


def test_sync_publishes_in_on_flush_and_async_as_soon_as_an_update_is_done():
    sync = train("sync")
    # one publication per flushed episode with updates (episode 0 only fills the buffer)
    assert sync.deterministic
    assert sync.version == 2
    asynchronous = train("async")
    assert not asynchronous.deterministic
    assert asynchronous.updates >= 1
    assert asynchronous.version == asynchronous.updates  # each update published
    assert asynchronous.pending_work() == 0


def test_every_learner_leaves_no_work_after_on_flush_and_joins_in_on_train_end():
    for learner in ("sequential", "async", "sync"):
        agent = train(learner)
        assert agent.pending_work() == 0
        assert agent.learner._thread is None


def test_a_reloaded_agent_acts_like_the_saved_one():
    agent = train("sync")
    clone = QMIX(spec_of(RendezvousEnv(max_cycles=10)), agent.config)
    clone.load_state_dict(agent.state_dict())
    assert clone.parameter_hash() == agent.parameter_hash()
    assert clone.version == agent.version
    assert clone.t_env == agent.t_env


class FailingLearner(QMIX):
    """A user's QMIX variant whose update raises on the learner thread."""

    def _update(self, job):
        raise RuntimeError("the update broke")


@pytest.mark.parametrize("learner", ["async", "sync"])
def test_an_error_on_the_learner_thread_surfaces_on_the_acting_thread(learner):
    env = RendezvousEnv(max_cycles=10)
    agent = FailingLearner(spec_of(env), dataclasses.replace(SMALL, learner=learner))
    with Trainer(lambda: RendezvousEnv(max_cycles=10), agent) as trainer:
        summary = trainer.run(episodes=3, seed=0, raise_on_failure=False)
    errors = [info.error for info in summary.exceptions]
    assert errors
    assert isinstance(errors[0], LearnerFailed)
    assert isinstance(errors[0].__cause__, RuntimeError)
    assert agent.learner._thread is None  # joined all the same


@pytest.mark.parametrize("body", ["gru", "mlp"])
def test_acting_in_numpy_computes_what_the_torch_network_computes(body):
    torch.manual_seed(0)
    net = AgentNetwork(input_dim=7, hidden_dim=16, n_actions=5, body=body)
    params = acting_copy(net)
    inputs = np.random.default_rng(0).normal(size=(3, 7)).astype(np.float32)
    hidden = np.random.default_rng(1).normal(size=(3, 16)).astype(np.float32)
    with torch.no_grad():
        q, h = net(torch.from_numpy(inputs), torch.from_numpy(hidden))
    q_np, h_np = numpy_forward(params, body, inputs, hidden)
    np.testing.assert_allclose(q_np, q.numpy(), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(h_np, h.numpy(), rtol=1e-4, atol=1e-5)


def test_an_episode_feeds_back_each_agents_last_action_as_acting_does():
    agent = train("sync", episodes=1)
    episode = agent.buffer.sample(agent.sample_rng, 1)[0]
    assert (episode.prev_actions[0] == -1).all()
    for t in range(episode.steps):
        acted = episode.active[t]
        expected = np.where(acted, episode.actions[t], episode.prev_actions[t])
        assert (episode.prev_actions[t + 1] == expected).all()
