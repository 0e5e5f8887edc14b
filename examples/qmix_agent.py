"""QMIX on the bundled Rendezvous env, with the sync learner (deterministic)."""

from marlspec import EnvSpec, Trainer
from marlspec.agents.qmix import QMIX, QMIXConfig
from marlspec.envs.rendezvous import RendezvousEnv

env = RendezvousEnv(max_cycles=20)
spec = EnvSpec(
    tuple(env.possible_agents),
    {a: env.observation_space(a) for a in env.possible_agents},
    {a: env.action_space(a) for a in env.possible_agents},
    has_state=True,
    state_space=env.state_space,
)
config = QMIXConfig(learner="sync", batch_size=8, epsilon_anneal_steps=500)
agent = QMIX(spec, config)
with Trainer(lambda: RendezvousEnv(max_cycles=20), agent) as trainer:
    summary = trainer.run(episodes=30, seed=0)

print(f"status: {summary.status}, steps: {summary.steps}")
print(f"updates: {agent.updates}, published: {agent.version}, pending: {agent.pending_work()}")
print(f"epsilon now: {agent.epsilon():.2f}")
print(f"parameters: {agent.parameter_hash()[:12]}")
