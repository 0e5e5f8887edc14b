"""Fault-check benchmark (issue 11): the quick fault profile's wall time, the connector's step
latency through the fault relay against direct, and the time from a fault to its finding.

1. ``marlspec check marlspec.ros:demo_env --faults quick`` as the library call
   (:func:`marlspec.conformance.faults.check_faults`): wall time (goal <= 90 s on 2 cores) and
   its matrix.
2. Connector step p50/p99, direct and through a fault-free relay, in interleaved rounds on one
   lockstep sim (3 robots): two connectors attached at once, one on the sim's topics and one on
   the relay's; only one steps at a time.
3. Time from fault to finding: the ``stall`` cell on ``marlspec.ros.mutants:newest_env`` (a
   connector that returns stale observations when its bound runs out): the cell's wall time,
   (the stall begins at message ``WINDOW_AT`` after the episode's first command, 1 s at the
   demo's 20 Hz; the finding can come no earlier than ``step_timeout`` later).

Usage: ``python benchmarks/bench_faults.py [--quick] [--steps N] [--rounds N]``
(``--quick``: the profile's ``stall`` cell alone for part 1, 60 steps per connector).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

import marlspec
from marlspec.conformance.fault_matrix import WINDOW_AT
from marlspec.conformance.faults import STEP_TIMEOUT, check_faults
from marlspec.ros import Ros2ParallelEnv, SimConfig, embedded_env, start_relay

ROBOTS = 3


def percentiles(samples: list[float]) -> tuple[float, float]:
    """p50 and p99 in ms."""
    ordered = sorted(samples)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return statistics.median(ordered) * 1e3, p99 * 1e3


def profile_wall(quick: bool) -> float:
    kinds = ["stall"] if quick else None
    started = time.perf_counter()
    report = check_faults("marlspec.ros:demo_env", "quick", kinds=kinds)
    wall = time.perf_counter() - started
    print(f"quick fault profile on marlspec.ros:demo_env{' (stall cell only)' if quick else ''}:")
    print(f"  verdict {report.verdict}, wall {wall:.1f} s (goal <= 90 s on 2 cores)")
    print("  fault            steps  timeouts  hangs  recovered  max step s  seconds")
    for row in report.meta["fault_matrix"]:
        print(
            f"  {row['label']:<15} {row['steps']:>6} {row['timeouts']:>9} {row['hangs']:>6} "
            f"{'yes' if row['recovered'] else 'no':>10} {row['max_step_s']:>11.3f} "
            f"{row['seconds']:>8.1f}"
        )
    return wall


def relay_latency(steps: int, rounds: int) -> None:
    direct = embedded_env(SimConfig(robots=ROBOTS, rate=0), max_steps=10**6)
    domain = direct.config.domain_id
    if domain is None:
        raise RuntimeError("the embedded env has no domain")
    relay, relayed = start_relay(direct.config, domain_id=domain)
    through = Ros2ParallelEnv(relayed, sim=relay)  # owns the relay
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {"direct": [], "relay": []}
    try:
        envs = {"direct": direct, "relay": through}
        for env in envs.values():
            env.reset(seed=0)
        per_round = max(1, steps // rounds)
        for r in range(rounds):
            for name in ("direct", "relay") if r % 2 == 0 else ("relay", "direct"):
                env = envs[name]
                for _ in range(per_round):
                    joint = {a: int(rng.integers(5)) for a in env.agents}
                    t = time.perf_counter()
                    env.step(joint)
                    times[name].append(time.perf_counter() - t)
                    if not env.agents:
                        env.reset(seed=r)
    finally:
        through.close()
        direct.close()
    d50, d99 = percentiles(times["direct"])
    r50, r99 = percentiles(times["relay"])
    print(f"connector step, lockstep sim, {ROBOTS} robots, {rounds} interleaved rounds:")
    print(f"  direct         {len(times['direct']):>5} steps  p50 {d50:7.3f} ms  p99 {d99:7.3f} ms")
    print(f"  through relay  {len(times['relay']):>5} steps  p50 {r50:7.3f} ms  p99 {r99:7.3f} ms")
    print(f"ratio relay p50 / direct p50 = {r50 / d50:.2f}x")


def fault_to_finding() -> None:
    started = time.perf_counter()
    report = check_faults("marlspec.ros.mutants:newest_env", "quick", kinds=["stall"])
    wall = time.perf_counter() - started
    clauses = sorted({g.clause for g in report.violation_groups})
    print("time from fault to finding (marlspec.ros.mutants:newest_env, stall cell):")
    print(
        f"  verdict {report.verdict} ({', '.join(clauses) or 'no finding'}), cell wall {wall:.1f} s"
    )
    print(
        f"  the stall begins at message {WINDOW_AT} after the episode's first command; "
        f"step_timeout {STEP_TIMEOUT:g} s bounds how soon the stale step can come"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one cell, 60 steps per connector")
    parser.add_argument("--steps", type=int, default=400, help="steps per connector")
    parser.add_argument("--rounds", type=int, default=8, help="interleaved rounds")
    args = parser.parse_args()
    steps = 60 if args.quick else args.steps
    print(f"marlspec {marlspec.__version__}, Python {platform.python_version()}")
    relay_latency(steps, 4 if args.quick else args.rounds)
    profile_wall(args.quick)
    fault_to_finding()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
