"""The event model: the stream of one short run, and what happens when something goes wrong."""

import io
import json
import math

from marlspec import (
    Callback,
    ContractViolation,
    ExceptionInfo,
    RandomAgent,
    StepData,
    TraceRecorder,
    Trainer,
    check_trace,
)
from marlspec.envs.rendezvous import RendezvousEnv


def show(trace: io.StringIO) -> None:
    for line in trace.getvalue().splitlines():
        record = json.loads(line)
        print(f"  {record['event']:<16} episode={record['episode']} step={record['step']}")
    print(f"check-trace verdict: {check_trace(io.StringIO(trace.getvalue())).verdict}")


def describe(info: ExceptionInfo) -> None:
    print(
        f"on_exception: scope={info.scope} phase={info.phase} source={info.source} "
        f"origin_episode={info.origin_episode} origin_step={info.origin_step}"
    )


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
describe(trainer.last_summary.exceptions[0])


# 3. A callback that raises in after_step of step 1, placed before the recorder.
class Fragile(Callback):
    def after_step(self, data: StepData) -> None:
        if data.step == 1:
            raise RuntimeError("fragile callback")


trace = io.StringIO()
callbacks = [Fragile(), TraceRecorder(trace)]
with Trainer(RendezvousEnv, RandomAgent(seed=0), callbacks, max_steps=3) as trainer:
    summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
print(f"status: {summary.status}, steps: {summary.steps}")
show(trace)
describe(summary.exceptions[0])
