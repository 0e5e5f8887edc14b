"""The event model: the stream of one short run, and what happens when a step goes wrong."""

import io
import json
import math

from marlspec import Callback, ContractViolation, RandomAgent, StepData, TraceRecorder, Trainer
from marlspec.envs.rendezvous import RendezvousEnv


def show(trace: io.StringIO) -> None:
    for line in trace.getvalue().splitlines():
        record = json.loads(line)
        print(f"  {record['event']:<16} episode={record['episode']} step={record['step']}")


# 1. One episode cut at two steps: the grammar's events, in order, with their indices.
trace = io.StringIO()
with Trainer(RendezvousEnv, RandomAgent(seed=0), [TraceRecorder(trace)], max_steps=2) as trainer:
    trainer.run(episodes=1, seed=0)
show(trace)


# 2. An env that returns a NaN reward at step 2 (clause TC-5).
class NanAtStepTwo(RendezvousEnv):
    def step(self, actions):
        observations, rewards, terminations, truncations, infos = super().step(actions)
        if self._t == 3:
            rewards = {agent: math.nan for agent in rewards}
        return observations, rewards, terminations, truncations, infos


seen: list[str] = []


class Learner(RandomAgent):
    def after_step(self, data: StepData) -> None:
        seen.append(f"agent saw step {data.step}")


class Logger(Callback):
    def after_step(self, data: StepData) -> None:
        seen.append(f"callback saw step {data.step}")


trace = io.StringIO()
with Trainer(NanAtStepTwo, Learner(seed=0), [Logger(), TraceRecorder(trace)]) as trainer:
    try:
        trainer.run(episodes=1, seed=0)
    except ContractViolation as err:
        print(f"run raised ContractViolation: {err.clause}")
print(seen)
show(trace)
info = trainer.last_summary.exceptions[0]
print(
    f"on_exception: scope={info.scope} phase={info.phase} source={info.source} "
    f"origin_episode={info.origin_episode} origin_step={info.origin_step}"
)
