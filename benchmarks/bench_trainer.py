"""How much the marlspec Trainer costs per step, against a bare PettingZoo loop.

Run with ``make bench`` (or ``.venv/bin/python benchmarks/bench_trainer.py``; ``--quick`` for a
few-second smoke run). The variants replay the same precomputed action script on the bundled
``RendezvousEnv`` (3 agents):

- ``bare``: ``env.reset(seed)`` then ``env.step`` until no agent is left, building each joint
  action dict from the script for the live agents;
- ``lean``: ``Trainer(env, agent, validation=None)`` with an agent that declares what it reads
  (``reads = Needs.OBSERVATIONS``: observations, rewards and dones) and learns in ``after_step``;
- ``off``: the same agent without the declaration: it gets the full default record;
- ``strict``: ``Trainer(env, agent, validation="strict")`` with the undeclared agent, every
  validator on.

Each agent builds the same dict for ``request.agents`` as the bare loop, and its ``after_step``
does the same trivial work. The variants are interleaved: each round runs every variant once (the
order rotates from round to round), and the report gives the median per variant, so drift on a
shared, noisy machine hits all of them alike. Goals: ``lean/bare <= 1.3x``, ``off/bare <=
1.6x`` and ``strict/bare <= 2.4x``. The script also times ``env.step`` alone, the floor any
trainer pays. It prints the figures and exits 0 whether or not the goals are met; speed is
measured here, never asserted in tests. ``benchmarks/compare_trainer.py`` runs it against two
source trees (before/after) interleaved.

``--only VARIANT`` runs one variant for profiling, for example::

    .venv/bin/python -m cProfile -s tottime benchmarks/bench_trainer.py --only strict --seconds 10

``--count VARIANT`` runs one variant once for an instruction count, which load does not change
(wall time on a shared machine does)::

    PYTHONPATH=src:.venv/lib/python3.11/site-packages valgrind --tool=callgrind \
        --toggle-collect=starmap_next --callgrind-out-file=/tmp/lean.cg \
        "$(readlink -f .venv/bin/python)" benchmarks/bench_trainer.py --count lean

(the interpreter itself, not the venv's link to it, under which callgrind wrote no profile here).
"""

from __future__ import annotations

import argparse
import gc
import itertools
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import marlspec
from marlspec import Trainer
from marlspec.envs.rendezvous import RendezvousEnv

try:  # absent before the needs declaration (a "before" tree): the agent then reads all
    from marlspec import Needs
except ImportError:  # pragma: no cover - only when benchmarking an older source tree
    Needs = None

N_AGENTS = 3
LEAN_GOAL = 1.3
OFF_GOAL = 1.6
STRICT_GOAL = 2.4
TARGET_ENV_US = 40.0
US = "\u00b5s"  # micro sign, escaped to keep the source ASCII

JointScript = list[list[dict[str, int]]]
"""Per episode, per step: one action for every possible agent."""


def make_script(
    agents: list[str], episodes: int, max_cycles: int, n_actions: int, seed: int
) -> JointScript:
    """The action script every variant replays (numpy-generated, stored as Python ints)."""
    rng = np.random.default_rng(seed)
    table = rng.integers(0, n_actions, size=(episodes, max_cycles, len(agents))).tolist()
    return [[dict(zip(agents, joint, strict=True)) for joint in episode] for episode in table]


class ScriptedAgent:
    """Answers each request with the script's actions for ``request.agents``."""

    def __init__(self, script: JointScript) -> None:
        self.script = script

    def get_action(self, request: Any) -> dict[str, int]:
        joint = self.script[request.episode][request.step]
        return {a: joint[a] for a in request.agents}


class LearningAgent(ScriptedAgent):
    """A scripted agent with an ``after_step`` hook (a learner's place); declares nothing, so it
    is handed the full default record."""

    def __init__(self, script: JointScript) -> None:
        super().__init__(script)
        self.transitions = 0

    def after_step(self, data: Any) -> None:
        self.transitions += 1


class LeanAgent(LearningAgent):
    """The same learner, declaring that it reads only observations, rewards and dones."""

    if Needs is not None:
        reads = Needs.OBSERVATIONS


# -- the variants: each returns (seconds, steps) for one run of every episode ---------------------


def run_bare(env: RendezvousEnv, script: JointScript, seed: int) -> tuple[float, int]:
    """The bare PettingZoo loop."""
    steps = 0
    start = time.perf_counter()
    for index, episode in enumerate(script):
        env.reset(seed=seed + index)
        t = 0
        while env.agents:
            joint = episode[t]
            env.step({a: joint[a] for a in env.agents})
            t += 1
        steps += t
    return time.perf_counter() - start, steps


def trainer_runner(
    validation: str | None, agent: type[ScriptedAgent] = LearningAgent
) -> Callable[[RendezvousEnv, JointScript, int], Any]:
    """A variant that runs ``Trainer(env, agent(script), validation=validation)``."""

    def run(env: RendezvousEnv, script: JointScript, seed: int) -> tuple[float, int]:
        # A fresh trainer per run, built outside the timed part: the event-order validator
        # of a trainer that already ran rejects a second on_train_start (EV-3).
        trainer = Trainer(env, agent(script), validation=validation)
        start = time.perf_counter()
        summary = trainer.run(episodes=len(script), seed=seed)
        elapsed = time.perf_counter() - start
        trainer.close()
        return elapsed, summary.steps

    return run


def run_env_alone(env: RendezvousEnv, script: JointScript, seed: int) -> tuple[float, int]:
    """Only the time inside ``env.step`` (actions built outside the timed calls)."""
    inside = 0.0
    steps = 0
    clock = time.perf_counter
    for index, episode in enumerate(script):
        env.reset(seed=seed + index)
        t = 0
        while env.agents:
            joint = episode[t]
            actions = {a: joint[a] for a in env.agents}
            before = clock()
            env.step(actions)
            inside += clock() - before
            t += 1
        steps += t
    return inside, steps


VARIANTS: dict[str, tuple[str, Callable[[RendezvousEnv, JointScript, int], Any]]] = {
    "bare": ("bare PettingZoo loop", run_bare),
    "lean": ("Trainer(None), declared reads", trainer_runner(None, LeanAgent)),
    "off": ("Trainer(validation=None)", trainer_runner(None)),
    "strict": ('Trainer(validation="strict")', trainer_runner("strict")),
    "env": ("env.step alone", run_env_alone),
}


@dataclass
class Samples:
    """Per-step seconds of every round of one variant."""

    label: str
    per_step: list[float] = field(default_factory=list)

    @property
    def median(self) -> float:
        return statistics.median(self.per_step)


def measure(
    names: list[str], *, max_cycles: int, episodes: int, seconds: float, min_rounds: int, seed: int
) -> tuple[dict[str, Samples], int, int]:
    """Interleaved rounds until ``seconds`` have passed (at least ``min_rounds``).

    Returns:
        The samples per variant, the number of rounds, and the steps in one run.
    """
    env = RendezvousEnv(n_agents=N_AGENTS, max_cycles=max_cycles)
    agents = list(env.possible_agents)
    script = make_script(agents, episodes, max_cycles, int(env.action_space(agents[0]).n), seed)
    samples = {name: Samples(VARIANTS[name][0]) for name in names}
    for name in names:  # warm-up: imports, caches, first-call costs
        VARIANTS[name][1](env, script[:1], seed)
    expected_steps: int | None = None
    rounds = 0
    began = time.perf_counter()
    while rounds < min_rounds or time.perf_counter() - began < seconds:
        shift = rounds % len(names)
        for name in names[shift:] + names[:shift]:
            gc.collect()
            elapsed, steps = VARIANTS[name][1](env, script, seed)
            if expected_steps is None:
                expected_steps = steps
            elif steps != expected_steps:
                raise SystemExit(
                    f"bench_trainer: {name} ran {steps} steps, another variant {expected_steps}: "
                    "the variants do not replay the same episodes"
                )
            samples[name].per_step.append(elapsed / steps)
        rounds += 1
    return samples, rounds, expected_steps or 0


def verdict(ratio: float, goal: float) -> str:
    return "met" if ratio <= goal else "MISSED"


def report(
    samples: dict[str, Samples], *, rounds: int, steps: int, args: argparse.Namespace
) -> None:
    print(
        f"marlspec {marlspec.__version__} trainer benchmark: RendezvousEnv ({N_AGENTS} agents, "
        f"max_cycles={args.max_cycles}), {args.episodes} episodes = {steps} steps per run"
    )
    print(
        f"{rounds} interleaved rounds in {args.seconds:g} s budget; median per variant "
        f"(min..max over rounds); Python {platform.python_version()} on {platform.machine()}"
    )
    print()
    print(f"{'variant':<30} {'steps/s':>10} {US + '/step':>9}   min..max {US}/step")
    for s in samples.values():
        lo, hi = min(s.per_step) * 1e6, max(s.per_step) * 1e6
        print(f"{s.label:<30} {1 / s.median:>10,.0f} {s.median * 1e6:>9.1f}   {lo:>7.1f}..{hi:.1f}")
    print()
    if "env" in samples:
        env_us = samples["env"].median * 1e6
        print(
            f"env.step alone: {env_us:.1f} {US}/step (the issue's target env steps in "
            f"~{TARGET_ENV_US:.0f} {US}; this env measured {env_us:.1f} {US})"
        )
    if "bare" in samples:
        bare = samples["bare"].median
        print(f"bare loop: {bare * 1e6:.1f} {US}/step")
        if "lean" in samples:
            ratio = samples["lean"].median / bare
            print(
                f"ratio trainer(declared reads)/bare = {ratio:.2f}x "
                f"(goal <= {LEAN_GOAL:.2f}x: {verdict(ratio, LEAN_GOAL)}; "
                f"+{(samples['lean'].median - bare) * 1e6:.1f} {US}/step)"
            )
        if "off" in samples:
            ratio = samples["off"].median / bare
            print(
                f"ratio trainer(validators off)/bare = {ratio:.2f}x "
                f"(goal <= {OFF_GOAL:.2f}x: {verdict(ratio, OFF_GOAL)}; "
                f"+{(samples['off'].median - bare) * 1e6:.1f} {US}/step)"
            )
        if "strict" in samples:
            ratio = samples["strict"].median / bare
            print(
                f"ratio trainer(all validators)/bare = {ratio:.2f}x "
                f"(goal <= {STRICT_GOAL:.2f}x: {verdict(ratio, STRICT_GOAL)}; "
                f"+{(samples['strict'].median - bare) * 1e6:.1f} {US}/step)"
            )


def count_one(name: str, *, max_cycles: int, episodes: int, seed: int) -> int:
    """One run of variant ``name`` after a warm-up, called through ``itertools.starmap`` so that
    ``valgrind --tool=callgrind --toggle-collect=starmap_next`` counts only its instructions
    (nothing else in the benchmark goes through ``starmap``). Returns the steps it ran."""
    env = RendezvousEnv(n_agents=N_AGENTS, max_cycles=max_cycles)
    agents = list(env.possible_agents)
    script = make_script(agents, episodes, max_cycles, int(env.action_space(agents[0]).n), seed)
    run = VARIANTS[name][1]
    run(env, script[:1], seed)
    run(env, script, seed)
    ((_, steps),) = list(itertools.starmap(run, [(env, script, seed)]))
    return int(steps)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="a ~3 s smoke run")
    parser.add_argument("--seconds", type=float, help="time budget (default 30, quick 2)")
    parser.add_argument("--episodes", type=int, help="episodes per run (default 10, quick 3)")
    parser.add_argument("--max-cycles", type=int, default=200, help="env max_cycles")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--only", choices=sorted(VARIANTS), action="append", help="run only these variants"
    )
    parser.add_argument("--json", metavar="PATH", help="also write the medians (s/step) as JSON")
    parser.add_argument(
        "--count",
        choices=sorted(VARIANTS),
        help="run this variant once, for callgrind's --toggle-collect=starmap_next (see docs)",
    )
    args = parser.parse_args(argv)
    if args.count:
        episodes = args.episodes or 3
        steps = count_one(args.count, max_cycles=args.max_cycles, episodes=episodes, seed=args.seed)
        print(f"{args.count}: {steps} steps counted (divide callgrind's Ir total by them)")
        return 0
    if args.seconds is None:
        args.seconds = 2.0 if args.quick else 30.0
    if args.episodes is None:
        args.episodes = 3 if args.quick else 10
    names = args.only or ["bare", "lean", "off", "strict", "env"]
    samples, rounds, steps = measure(
        names,
        max_cycles=args.max_cycles,
        episodes=args.episodes,
        seconds=args.seconds,
        min_rounds=3 if args.quick else 5,
        seed=args.seed,
    )
    report(samples, rounds=rounds, steps=steps, args=args)
    if args.json:
        medians = {name: s.median for name, s in samples.items()}
        Path(args.json).write_text(json.dumps({"rounds": rounds, "median": medians}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
