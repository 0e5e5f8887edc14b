"""What QMIX's learner placement costs the action path: async, process and sequential.

Run with ``.venv/bin/python benchmarks/bench_qmix.py`` (``--quick`` for a few-second smoke run).
The agent is the one ``marlspec experiment action-age`` trains (``TimedQMIX``: a GRU of 64 units,
batches of 32 episodes, one update every 4 transitions from the first stored episode on), on a
plain in-process env with the ROS task's spaces (3 agents, 12 observation entries, 5 actions)
that paces its steps at ``--rate`` Hz on the steady clock, as the sim's timer does, so the
learner competes with acting the way it does on the graph, without ROS in the figures.

Per placement it reports:

- **act latency**: from the env's step returning to the next ``step`` call, i.e. everything the
  trainer does in between (validators off: the agent's ``after_step``, which runs a sequential
  update inline, and ``get_action``), p50 and p99 over all steps and over the steps whose action
  overlapped an update;
- ``get_action`` alone while an update runs (the goal of issue #12: p99 <= 2 ms on 2 cores;
  ``async`` shares the interpreter lock with its learner thread, ``process`` does not);
  with the share of those calls in which the acting thread blocked (a voluntary context
  switch: waiting for the interpreter lock) or was preempted by the kernel (an involuntary one:
  the cores are busy), which tells the lock from the machine's load;
- updates per second, and the mean wall time of one update.

The ``process`` learner is started and waited for before its run (its start-up, mostly
importing torch, is seconds: the first episode of a training run hides it). All placements run
in one invocation, one after the other (``--modes`` picks them), so their
figures are taken at the same load; the machine's load average is printed with them.

It prints the figures and exits 0 whether or not the goal is met; speed is measured here, never
asserted in tests.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

import marlspec
from marlspec import EnvSpec, Trainer
from marlspec.agents.qmix import QMIXConfig
from marlspec.agents.qmix_process import ProcessLearner
from marlspec.experiment.agent import TimedQMIX
from marlspec.trainer.agent import ActionRequest

AGENTS = ["robot_0", "robot_1", "robot_2"]
OBS = 12
ACTIONS = 5
ASYNC_P99_GOAL_MS = 2.0


class PacedEnv(ParallelEnv):  # type: ignore[misc]
    """3 agents, random observations, one step per period of ``rate`` Hz (steady clock)."""

    metadata = {"name": "paced_v0"}  # noqa: RUF012

    def __init__(self, rate: float, steps: int) -> None:
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self.period = 1.0 / rate
        self.steps = steps
        self.rng = np.random.default_rng(0)
        self.gaps: list[float] = []
        """Seconds from each ``step`` return to the next ``step`` call (within an episode)."""
        self._returned: float | None = None
        self._tick = time.monotonic()

    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (OBS,), np.float32)

    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(ACTIONS)

    def _obs(self) -> dict[str, np.ndarray]:
        return {a: self.rng.uniform(-1, 1, OBS).astype(np.float32) for a in self.agents}

    def reset(self, seed: int | None = None, options: Any = None) -> tuple[dict, dict]:
        self.agents, self.t, self._returned = list(self.possible_agents), 0, None
        self._tick = time.monotonic()
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[dict, dict, dict, dict, dict]:
        called = time.perf_counter()
        if self._returned is not None:
            self.gaps.append(called - self._returned)
        self._tick += self.period  # the next commit of a timer-driven sim
        delay = self._tick - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:  # late: the sim would have committed without us; start the next period now
            self._tick = time.monotonic()
        self.t += 1
        done = self.t >= self.steps
        obs = self._obs()
        out = (
            obs,
            dict.fromkeys(self.agents, 0.0),
            dict.fromkeys(self.agents, False),
            dict.fromkeys(self.agents, done),
            {a: {} for a in self.agents},
        )
        if done:
            self.agents = []
            self._returned = None
        else:
            self._returned = time.perf_counter()
        return out


class BenchQMIX(TimedQMIX):
    """``TimedQMIX`` that also times ``get_action`` and notes which steps overlapped an update."""

    def __init__(self, spec: EnvSpec, config: QMIXConfig) -> None:
        super().__init__(spec, config)
        self.act_busy: list[float] = []
        self.overlapped: list[bool] = []
        self.switches: list[tuple[int, int]] = []
        """Per ``get_action`` while updating: the acting thread's voluntary (it waited: for the
        interpreter lock, say) and involuntary (the kernel preempted it) context switches."""

    def get_action(self, request: ActionRequest) -> dict[str, int]:
        running = self.learner.running
        before = resource.getrusage(resource.RUSAGE_THREAD)
        started = time.perf_counter()
        actions = super().get_action(request)
        if running:
            self.act_busy.append(time.perf_counter() - started)
            after = resource.getrusage(resource.RUSAGE_THREAD)
            self.switches.append(
                (after.ru_nvcsw - before.ru_nvcsw, after.ru_nivcsw - before.ru_nivcsw)
            )
        if request.step > 0:
            self.overlapped.append(self.last_action.update_in_progress)
        return actions


def waits(switches: list[tuple[int, int]]) -> str:
    if not switches:
        return "no calls"
    waited = sum(1 for v, _ in switches if v) / len(switches)
    preempted = sum(1 for _, i in switches if i) / len(switches)
    return f"{waited:.0%} of them waited (lock), {preempted:.0%} were preempted (kernel)"


def ms(values: list[float], q: float) -> str:
    return f"{np.percentile(np.array(values) * 1e3, q):.2f}" if values else "-"


def run(mode: str, rate: float, episodes: int, steps: int) -> None:
    env = PacedEnv(rate, steps)
    spec = EnvSpec(
        tuple(AGENTS),
        {a: env.observation_space(a) for a in AGENTS},
        {a: env.action_space(a) for a in AGENTS},
    )
    agent = BenchQMIX(
        spec,
        QMIXConfig(
            learner=mode,
            rnn_hidden_dim=64,
            batch_size=32,
            learning_starts=1,
            update_every_steps=4,
            epsilon_anneal_steps=episodes * steps,
            seed=0,
            learner_threads=1,
        ),
    )
    if isinstance(agent.learner, ProcessLearner):  # leave its start-up (importing torch) out
        agent.learner.launch()
        agent.learner.wait_ready()
    started = time.monotonic()
    with Trainer(env, agent, validation=None) as trainer:
        trainer.run(episodes=episodes, seed=0)
    wall = time.monotonic() - started
    gaps = env.gaps
    busy = [g for g, o in zip(gaps, agent.overlapped, strict=False) if o]
    updates = agent.update_times()
    print(
        f"{mode}: act latency p50 {ms(gaps, 50)} ms, p99 {ms(gaps, 99)} ms over {len(gaps)} "
        f"steps; while an update runs p50 {ms(busy, 50)} ms, p99 {ms(busy, 99)} ms "
        f"({len(busy)} steps)"
    )
    if mode == "sequential":
        print(f"{mode}: get_action never runs during an update (updates run inline)")
    else:
        print(
            f"{mode}: get_action while an update runs p50 {ms(agent.act_busy, 50)} ms, "
            f"p99 {ms(agent.act_busy, 99)} ms ({len(agent.act_busy)} calls); "
            f"{waits(agent.switches)}"
        )
    mean_update = f"{np.mean(updates) * 1e3:.0f}" if updates else "-"
    print(
        f"{mode}: {agent.updates} updates in {wall:.1f} s = {agent.updates / wall:.2f} per s; "
        f"one update {mean_update} ms mean; {agent.learner.dropped} requests dropped"
    )
    if mode in ("async", "process") and agent.act_busy:
        p99 = float(np.percentile(agent.act_busy, 99) * 1e3)
        verdict = "met" if p99 <= ASYNC_P99_GOAL_MS else "NOT met"
        print(f"goal {mode} get_action p99 <= {ASYNC_P99_GOAL_MS} ms while updating: {verdict}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few-second smoke run")
    parser.add_argument("--rate", type=float, default=20.0, help="steps per second (default 20)")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=100, help="steps per episode")
    parser.add_argument(
        "--modes",
        default="async,process,sequential",
        help="placements to run, in order (default async,process,sequential)",
    )
    args = parser.parse_args()
    episodes, steps = (2, 12) if args.quick else (args.episodes, args.steps)
    print(
        f"marlspec {marlspec.__version__}, Python {platform.python_version()}, "
        f"{platform.machine()}; {episodes} episodes of {steps} steps at {args.rate:g} Hz; "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start"
    )
    for mode in args.modes.split(","):
        run(mode.strip(), args.rate, episodes, steps)
    print(f"load average {os.getloadavg()[0]:.2f} at end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
