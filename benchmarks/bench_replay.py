"""rosbag2 replay throughput against a raw rosbags read of the same messages, in one run.

Run with ``make bench`` (or ``.venv/bin/python benchmarks/bench_replay.py``; ``--quick`` for a
few-second smoke run). The script writes a bag of small messages (``geometry_msgs/msg/Pose2D``,
28 bytes, on one topic that is also the step driver: one message per transition) in each
storage, and times, interleaved round by round (the order rotating), every variant on the same
bag:

- ``raw``: ``rosbags.rosbag2.Reader`` iterating every message (bytes only);
- ``raw+decode``: the same, deserializing each message (``Typestore.deserialize_cdr``): what
  any consumer of the fields must do, the baseline of the goal;
- ``env``: ``RosbagReplayEnv(bag, mapping)`` (opening, reading, sorting, decoding, building the
  frames) and a bare PettingZoo loop over every episode with the logged actions;
- ``trainer``: ``Trainer(env, LoggedActionAgent(env), validation=None)``, env construction
  included;
- ``replay_bag``: what ``marlspec replay`` runs: every validator (collect mode) and the StepData
  digest.

Goal (issue #6): replay >= 0.5x the raw read and >= 50k transitions/s for small messages. The
script prints whether each replay variant meets it against ``raw+decode`` and exits 0 either
way: speed is measured here, never asserted in tests. It also reports the cost of recording
(``BagRecorder``) on the bundled RendezvousEnv.
"""

from __future__ import annotations

import argparse
import gc
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import marlspec
from marlspec import RandomAgent, Trainer
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.replay import BagRecorder, LoggedActionAgent, RosbagReplayEnv, replay_bag
from marlspec.replay.mapping import parse_mapping

RATIO_GOAL = 0.5
RATE_GOAL = 50_000.0
MAPPING = parse_mapping(
    {
        "step": {"rule": "driver", "topic": "/pose"},
        "agents": {"robot": {"observation": [{"topic": "/pose", "fields": ["x", "y", "theta"]}]}},
    },
    "bench mapping",
)


def write_bag(path: Path, storage: str, messages: int) -> None:
    """``messages`` Pose2D messages at 100 Hz of log time on ``/pose``."""
    store = get_typestore(Stores.ROS2_JAZZY)
    pose = store.types["geometry_msgs/msg/Pose2D"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connection = writer.add_connection("/pose", pose.__msgtype__, typestore=store)
        for i in range(messages):
            data = store.serialize_cdr(pose(x=i * 0.01, y=0.5, theta=i * 1e-3), pose.__msgtype__)
            writer.write(connection, 1_000_000_000 + i * 10_000_000, data)


def run_raw(path: Path) -> int:
    with Reader(path) as reader:
        return sum(1 for _ in reader.messages())


def run_raw_decode(path: Path) -> int:
    store = get_typestore(Stores.ROS2_JAZZY)
    count = 0
    with Reader(path) as reader:
        for connection, _, data in reader.messages():
            store.deserialize_cdr(data, connection.msgtype)
            count += 1
    return count


def run_env(path: Path) -> int:
    env = RosbagReplayEnv(path, MAPPING)
    steps = 0
    for index in range(env.num_episodes):
        env.reset(seed=index)
        while env.agents:
            env.step(dict(env.logged_actions()))
            steps += 1
    return steps


def run_trainer(path: Path) -> int:
    env = RosbagReplayEnv(path, MAPPING)
    summary = Trainer(env, LoggedActionAgent(env), validation=None).run(env.num_episodes, seed=0)
    return summary.steps


def run_replay_bag(path: Path) -> int:
    result = replay_bag(path, MAPPING)
    if result.findings:
        raise SystemExit(f"bench_replay: unexpected findings {[str(f) for f in result.findings]}")
    return result.transitions


VARIANTS: dict[str, tuple[str, Callable[[Path], int]]] = {
    "raw": ("raw rosbags read (bytes)", run_raw),
    "raw+decode": ("raw rosbags read + deserialize", run_raw_decode),
    "env": ("RosbagReplayEnv, bare loop", run_env),
    "trainer": ("Trainer(validation=None)", run_trainer),
    "replay_bag": ("replay_bag (validators+digest)", run_replay_bag),
}
REPLAY = ("env", "trainer", "replay_bag")


@dataclass
class Samples:
    label: str
    rate: list[float] = field(default_factory=list)
    count: int = 0

    @property
    def median(self) -> float:
        return statistics.median(self.rate)


def measure(
    path: Path, names: list[str], *, seconds: float, min_rounds: int
) -> tuple[dict[str, Samples], int]:
    samples = {name: Samples(VARIANTS[name][0]) for name in names}
    for name in names:  # warm-up: imports, typestore code generation, caches
        VARIANTS[name][1](path)
    rounds = 0
    began = time.perf_counter()
    while rounds < min_rounds or time.perf_counter() - began < seconds:
        shift = rounds % len(names)
        for name in names[shift:] + names[:shift]:
            gc.collect()
            start = time.perf_counter()
            count = VARIANTS[name][1](path)
            samples[name].rate.append(count / (time.perf_counter() - start))
            samples[name].count = count
        rounds += 1
    return samples, rounds


def recording_cost(episodes: int, repeats: int) -> tuple[float, float, int]:
    """µs per step of a Rendezvous run without and with a BagRecorder (mcap, default chunks)."""

    def run(record: bool) -> tuple[float, int]:
        with tempfile.TemporaryDirectory() as tmp:
            callbacks = [BagRecorder(Path(tmp) / "run")] if record else []
            trainer = Trainer(RendezvousEnv(max_cycles=200), RandomAgent(0), callbacks)
            start = time.perf_counter()
            summary = trainer.run(episodes, seed=0)
            return time.perf_counter() - start, summary.steps

    run(True)
    plain = [run(False) for _ in range(repeats)]
    recorded = [run(True) for _ in range(repeats)]
    steps = plain[0][1]
    return (
        statistics.median(t for t, _ in plain) / steps * 1e6,
        statistics.median(t for t, _ in recorded) / steps * 1e6,
        steps,
    )


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="a few-second smoke run")
    parser.add_argument("--messages", type=int, help="messages in the bag (default 20000)")
    parser.add_argument("--seconds", type=float, help="time budget per storage (default 15)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), action="append")
    args = parser.parse_args(argv)
    messages = args.messages or (1_000 if args.quick else 20_000)
    seconds = args.seconds if args.seconds is not None else (0.0 if args.quick else 15.0)
    storages = args.storage or ["mcap", "sqlite3"]
    names = list(VARIANTS)
    print(
        f"marlspec {marlspec.__version__} replay benchmark: {messages} geometry_msgs/msg/Pose2D "
        f"messages on one driver topic (one transition each); rosbags {version('rosbags')}, "
        f"Python {platform.python_version()} on {platform.machine()}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for storage in storages:
            path = Path(tmp) / f"bag_{storage}"
            write_bag(path, storage, messages)
            samples, rounds = measure(
                path, names, seconds=seconds, min_rounds=1 if args.quick else 5
            )
            print()
            print(
                f"[{storage}] {rounds} interleaved rounds, {seconds:g} s budget; median per "
                "variant (min..max over rounds)"
            )
            print(f"{'variant':<34} {'per second':>11}   min..max")
            for s in samples.values():
                print(f"{s.label:<34} {s.median:>11,.0f}   {min(s.rate):,.0f}..{max(s.rate):,.0f}")
            base = samples["raw+decode"].median
            for name in REPLAY:
                rate = samples[name].median
                ratio = rate / base
                ok = ratio >= RATIO_GOAL and rate >= RATE_GOAL
                print(
                    f"[{storage}] {name}: {rate:,.0f} transitions/s = {ratio:.2f}x raw+decode, "
                    f"{rate / samples['raw'].median:.2f}x raw bytes (goal >= {RATIO_GOAL}x and "
                    f">= {RATE_GOAL:,.0f}/s: {verdict(ok)})"
                )
    plain, recorded, steps = recording_cost(1 if args.quick else 10, 1 if args.quick else 5)
    print()
    print(
        f"recording: RendezvousEnv run of {steps} steps (strict validators): {plain:.1f} us/step "
        f"without, {recorded:.1f} us/step with BagRecorder (mcap) = +{recorded - plain:.1f} us/step"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
