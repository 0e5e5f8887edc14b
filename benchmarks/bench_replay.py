"""rosbag2 replay throughput against a raw rosbags read of the same messages, in one run.

Run with ``make bench`` (or ``.venv/bin/python benchmarks/bench_replay.py``; ``--quick`` for a
few-second smoke run). The script writes, with rosbags into a temp dir, in each storage:

- a **real-world-shaped bag** (issue #13 item 7): ``/odom`` (``nav_msgs/msg/Odometry``, 50 Hz of
  stamps, logged in bursts of four at one log time, as a bridge's timer hands them over), ``/tf``
  (``tf2_msgs/msg/TFMessage``, logged at the very log times of ``/odom``: ties across topics, and
  now and then a ``map -> odom`` transform the mapping filters out) and ``/goal_pose``
  (``geometry_msgs/msg/PoseStamped``, 1 Hz); ``/odom`` drives the steps, so one ``/odom``
  message is one transition and the bag holds about 2.1 messages per transition;
- the **small-message bag** of issue #6 (``geometry_msgs/msg/Pose2D`` on one driver topic).

and times, interleaved round by round (the order rotating), every variant on the same bag:

- ``raw``: ``rosbags.rosbag2.Reader`` iterating every message (bytes only);
- ``raw+decode``: the same, deserializing each message (``Typestore.deserialize_cdr``): what
  any consumer of the fields must do, the baseline of the goals;
- ``env``: ``RosbagReplayEnv(bag, mapping)`` (open, read, sort, decode, build the frames) and a
  bare PettingZoo loop over every episode with the logged actions;
- ``trainer_obs``: ``Trainer(env, agent, validation=None)`` with an agent that declares
  ``reads = Needs.OBSERVATIONS``, env construction included;
- ``trainer``: the same with an agent that declares nothing (the full record);
- ``replay_bag``: what ``marlspec replay`` runs in its process: every validator (collect mode)
  and the StepData digest;
- ``cli``: ``marlspec replay BAG --mapping FILE --json PATH`` as a child process, interpreter
  start-up and imports included (real bag only);
- ``mcapcheck`` (mcap bags): the summary check alone, ``mcap_error`` on each file of the bag, as
  written (rosbags leaves every CRC at zero), and ``mcapcheck_crc`` the same on a copy with
  every CRC stored as rosbag2 stores them (each chunk's, the data section's, the summary's).
  ``replay_bag`` runs the check before it reads the messages and has no switch to leave it
  out, so its share is the check's median time over ``replay_bag``'s on the bag as written.

Each replay variant is reported in transitions per second and as a ratio to ``raw+decode`` of
the same bag: the raw read's time over the variant's time for the whole bag (so the ratio does
not depend on how many messages make a transition). Goals (issue #13): env >= 0.7x, trainer
>= 0.4x, ``marlspec replay`` >= 0.25x. The script prints whether each is met and exits 0 either
way: speed is measured here, never asserted in tests. It also reports the cost of recording
(``BagRecorder``) on the bundled RendezvousEnv.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import math
import os
import platform
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
import tomllib
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import marlspec
from marlspec import Needs, RandomAgent, Trainer
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.replay import BagRecorder, LoggedActionAgent, RosbagReplayEnv, replay_bag
from marlspec.replay.mapping import TopicMapping, parse_mapping
from marlspec.replay.mcapcheck import mcap_error
from marlspec.trainer.agent import ActionRequest

GOALS = {"env": 0.7, "trainer_obs": 0.4, "trainer": 0.4, "replay_bag": 0.25, "cli": 0.25}
START_NS = 1_700_000_000_000_000_000

SMALL_MAPPING = parse_mapping(
    {
        "step": {"rule": "driver", "topic": "/pose"},
        "agents": {"robot": {"observation": [{"topic": "/pose", "fields": ["x", "y", "theta"]}]}},
    },
    "bench mapping",
)
REAL_MAPPING_TEXT = """\
version = 1
[step]
rule = "driver"
topic = "/odom"
[episode]
steps = 500
[agents.robot]
reward = { function = "observation_delta_norm", components = [0, 1] }
[[agents.robot.observation]]
topic = "/odom"
fields = ["pose.pose.position.x", "pose.pose.position.y",
          "pose.pose.orientation.z", "pose.pose.orientation.w"]
[[agents.robot.observation]]
topic = "/tf"
fields = ["transforms[0].transform.translation.x", "transforms[0].transform.translation.y"]
where = { "transforms[0].child_frame_id" = "base_footprint" }
[[agents.robot.observation]]
topic = "/goal_pose"
fields = ["pose.position.x", "pose.position.y"]
[[agents.robot.action]]
topic = "/odom"
fields = ["twist.twist.linear.x", "twist.twist.angular.z"]
"""


@dataclass(frozen=True)
class BenchBag:
    name: str
    path: Path
    mapping: TopicMapping
    mapping_file: Path | None
    transitions: int
    crc_copy: Path | None = None
    """For an mcap bag: a copy with every CRC stored (:func:`store_crcs`)."""


def write_small_bag(path: Path, storage: str, messages: int) -> None:
    """``messages`` Pose2D messages at 100 Hz of log time on ``/pose``."""
    store = get_typestore(Stores.ROS2_JAZZY)
    pose = store.types["geometry_msgs/msg/Pose2D"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connection = writer.add_connection("/pose", pose.__msgtype__, typestore=store)
        for i in range(messages):
            data = store.serialize_cdr(pose(x=i * 0.01, y=0.5, theta=i * 1e-3), pose.__msgtype__)
            writer.write(connection, 1_000_000_000 + i * 10_000_000, data)


def write_real_bag(path: Path, storage: str, odometries: int) -> None:
    """Odometry + TF (ties in log time) + a 1 Hz goal pose, as a Nav2 robot's bag holds them."""
    store = get_typestore(Stores.ROS2_JAZZY)
    t = store.types
    header_t, time_t = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
    point_t, quat_t, vec_t = (
        t["geometry_msgs/msg/Point"],
        t["geometry_msgs/msg/Quaternion"],
        t["geometry_msgs/msg/Vector3"],
    )
    pose_t, twist_t = t["geometry_msgs/msg/Pose"], t["geometry_msgs/msg/Twist"]
    pose_cov_t, twist_cov_t = (
        t["geometry_msgs/msg/PoseWithCovariance"],
        t["geometry_msgs/msg/TwistWithCovariance"],
    )
    odom_t, tf_t = t["nav_msgs/msg/Odometry"], t["tf2_msgs/msg/TFMessage"]
    stamped_t, transform_t = (
        t["geometry_msgs/msg/TransformStamped"],
        t["geometry_msgs/msg/Transform"],
    )
    pose_stamped_t = t["geometry_msgs/msg/PoseStamped"]
    covariance = np.diag([1e-3, 1e-3, 1e6, 1e6, 1e6, 1e-2]).ravel()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    x = y = yaw = 0.0
    v, w, dt = 0.2, 0.3, 0.02
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        odom = writer.add_connection("/odom", odom_t.__msgtype__, typestore=store)
        tf = writer.add_connection("/tf", tf_t.__msgtype__, typestore=store)
        goal = writer.add_connection("/goal_pose", pose_stamped_t.__msgtype__, typestore=store)
        for i in range(odometries):
            stamp_ns = START_NS + i * 20_000_000
            log_ns = START_NS + (i // 4 + 1) * 80_000_000  # bursts of four at one log time
            x += v * dt * math.cos(yaw)
            y += v * dt * math.sin(yaw)
            yaw += w * dt
            stamp = time_t(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
            rotation = quat_t(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
            header = header_t(stamp=stamp, frame_id="odom")
            message = odom_t(
                header=header,
                child_frame_id="base_footprint",
                pose=pose_cov_t(
                    pose=pose_t(position=point_t(x=x, y=y, z=0.0), orientation=rotation),
                    covariance=covariance,
                ),
                twist=twist_cov_t(
                    twist=twist_t(
                        linear=vec_t(x=v, y=0.0, z=0.0), angular=vec_t(x=0.0, y=0.0, z=w)
                    ),
                    covariance=covariance,
                ),
            )
            writer.write(odom, log_ns, store.serialize_cdr(message, odom_t.__msgtype__))
            frames = [
                stamped_t(
                    header=header,
                    child_frame_id="base_footprint",
                    transform=transform_t(translation=vec_t(x=x, y=y, z=0.0), rotation=rotation),
                )
            ]
            writer.write(tf, log_ns, store.serialize_cdr(tf_t(transforms=frames), tf_t.__msgtype__))
            if i % 10 == 5:  # a localisation node's map -> odom, on the same topic
                other = stamped_t(
                    header=header_t(stamp=stamp, frame_id="map"),
                    child_frame_id="odom",
                    transform=transform_t(
                        translation=vec_t(x=0.01, y=0.0, z=0.0),
                        rotation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                writer.write(
                    tf, log_ns, store.serialize_cdr(tf_t(transforms=[other]), tf_t.__msgtype__)
                )
            if i % 50 == 0:  # the goal, at 1 Hz
                target = pose_stamped_t(
                    header=header_t(stamp=stamp, frame_id="map"),
                    pose=pose_t(
                        position=point_t(x=1.0 + i * 1e-3, y=2.0, z=0.0),
                        orientation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                writer.write(goal, log_ns, store.serialize_cdr(target, pose_stamped_t.__msgtype__))


def store_crcs(path: Path) -> None:
    """Write into the mcap file ``path`` the CRCs rosbags' writer leaves at zero ("not
    computed"): each chunk's (of its uncompressed records), then the data section's (in its
    ``DataEnd`` record), then the summary's (in the footer), as rosbag2's writer stores them."""
    raw = bytearray(path.read_bytes())
    pos = 8
    while pos + 9 <= len(raw):
        op, (length,) = raw[pos], struct.unpack_from("<Q", raw, pos + 1)
        body = pos + 9
        if op == 0x06:  # chunk: start, end, size, CRC, compression, records length, records
            (named,) = struct.unpack_from("<I", raw, body + 28)
            if named:
                raise SystemExit(f"bench_replay: {path} has compressed chunks")
            records = body + 32 + named + 8
            struct.pack_into("<I", raw, body + 24, zlib.crc32(raw[records : body + length]))
        elif op == 0x0F:  # DataEnd: the CRC of every byte before it
            struct.pack_into("<I", raw, body, zlib.crc32(raw[:pos]))
            break
        pos = body + length
    footer = len(raw) - 8 - 29
    (summary,) = struct.unpack_from("<Q", raw, footer + 9)
    if summary:
        crc = zlib.crc32(raw[footer : footer + 25], zlib.crc32(raw[summary:footer]))
        struct.pack_into("<I", raw, footer + 25, crc)
    path.write_bytes(bytes(raw))


def crc_copy(path: Path) -> Path:
    """A copy of the mcap bag directory ``path`` with every CRC stored."""
    copy = path.with_name(f"{path.name}_crc")
    shutil.copytree(path, copy)
    for file in copy.glob("*.mcap"):
        store_crcs(file)
    return copy


def _check_mcap(path: Path | None) -> None:
    for file in sorted(path.glob("*.mcap")) if path is not None else ():
        error = mcap_error(file)
        if error is not None:
            raise SystemExit(f"bench_replay: the mcap check failed on its own bag: {error}")


def run_raw(bag: BenchBag) -> int:
    with Reader(bag.path) as reader:
        for _ in reader.messages():
            pass
    return bag.transitions


def run_raw_decode(bag: BenchBag) -> int:
    store = get_typestore(Stores.ROS2_JAZZY)
    decode = store.deserialize_cdr
    with Reader(bag.path) as reader:
        for connection, _, data in reader.messages():
            decode(data, connection.msgtype)
    return bag.transitions


def run_env(bag: BenchBag) -> int:
    env = RosbagReplayEnv(bag.path, bag.mapping)
    steps = 0
    for index in range(env.num_episodes):
        env.reset(seed=index)
        while env.agents:
            env.step(dict(env.logged_actions()))
            steps += 1
    return steps


class ObservingAgent(LoggedActionAgent):
    """Logged actions, declaring that it reads observations (what a learner reads)."""

    reads = Needs.OBSERVATIONS


class UndeclaredAgent:
    """Logged actions from an agent that declares nothing: it gets the full record."""

    def __init__(self, env: RosbagReplayEnv) -> None:
        self.env = env

    def get_action(self, request: ActionRequest) -> Mapping[str, Any]:
        logged = self.env.logged_actions()
        return {a: logged.get(a) for a in request.agents}


def run_trainer_obs(bag: BenchBag) -> int:
    env = RosbagReplayEnv(bag.path, bag.mapping)
    summary = Trainer(env, ObservingAgent(env), validation=None).run(env.num_episodes, seed=0)
    return summary.steps


def run_trainer(bag: BenchBag) -> int:
    env = RosbagReplayEnv(bag.path, bag.mapping)
    summary = Trainer(env, UndeclaredAgent(env), validation=None).run(env.num_episodes, seed=0)
    return summary.steps


def run_replay_bag(bag: BenchBag) -> int:
    result = replay_bag(bag.path, bag.mapping)
    if result.findings:
        raise SystemExit(f"bench_replay: unexpected findings {[str(f) for f in result.findings]}")
    return result.transitions


def run_cli(bag: BenchBag) -> int:
    if bag.mapping_file is None:
        raise SystemExit("bench_replay: the cli variant needs a mapping file")
    report = bag.path.parent / f"{bag.path.name}.json"
    command = [sys.executable, "-m", "marlspec", "replay", str(bag.path)]
    command += ["--mapping", str(bag.mapping_file), "--json", str(report)]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench_replay: marlspec replay exited {done.returncode}: {done.stderr}")
    return bag.transitions


def run_mcapcheck(bag: BenchBag) -> int:
    _check_mcap(bag.path)
    return bag.transitions


def run_mcapcheck_crc(bag: BenchBag) -> int:
    _check_mcap(bag.crc_copy)
    return bag.transitions


VARIANTS: dict[str, tuple[str, Callable[[BenchBag], int]]] = {
    "raw": ("raw rosbags read (bytes)", run_raw),
    "raw+decode": ("raw rosbags read + deserialize", run_raw_decode),
    "env": ("RosbagReplayEnv, bare loop", run_env),
    "trainer_obs": ("Trainer(None), reads=OBSERVATIONS", run_trainer_obs),
    "trainer": ("Trainer(None), undeclared agent", run_trainer),
    "replay_bag": ("replay_bag (validators+digest)", run_replay_bag),
    "cli": ("marlspec replay (child process)", run_cli),
    "mcapcheck": ("mcap_error alone (the bag as written)", run_mcapcheck),
    "mcapcheck_crc": ("mcap_error alone (every CRC stored)", run_mcapcheck_crc),
}
REPLAY = ("env", "trainer_obs", "trainer", "replay_bag", "cli")
MCAP_ONLY = ("mcapcheck", "mcapcheck_crc")


@dataclass
class Samples:
    label: str
    seconds: list[float] = field(default_factory=list)
    count: int = 0

    @property
    def median(self) -> float:
        """Median seconds for the whole bag."""
        return statistics.median(self.seconds)


def measure(
    bag: BenchBag, names: list[str], *, seconds: float, min_rounds: int
) -> tuple[dict[str, Samples], int]:
    samples = {name: Samples(VARIANTS[name][0]) for name in names}
    for name in names:  # warm-up: imports, typestore code generation, caches
        VARIANTS[name][1](bag)
    rounds = 0
    began = time.perf_counter()
    while rounds < min_rounds or time.perf_counter() - began < seconds:
        shift = rounds % len(names)
        for name in names[shift:] + names[:shift]:
            gc.collect()
            start = time.perf_counter()
            count = VARIANTS[name][1](bag)
            samples[name].seconds.append(time.perf_counter() - start)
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


def report(tag: str, samples: dict[str, Samples], rounds: int, budget: float) -> None:
    print()
    print(f"[{tag}] {rounds} interleaved rounds, {budget:g} s budget; median per variant")
    print(f"{'variant':<36} {'transitions/s':>13}   min..max")
    for s in samples.values():
        rates = [s.count / t for t in s.seconds]
        print(f"{s.label:<36} {s.count / s.median:>13,.0f}   {min(rates):,.0f}..{max(rates):,.0f}")
    base = samples["raw+decode"].median
    for name in REPLAY:
        if name not in samples:
            continue
        s = samples[name]
        ratio = base / s.median
        goal = GOALS[name]
        print(
            f"[{tag}] {name}: {s.count / s.median:,.0f} transitions/s = {ratio:.2f}x raw+decode, "
            f"{samples['raw'].median / s.median:.2f}x raw bytes (goal >= {goal}x: "
            f"{verdict(ratio >= goal)})"
        )
    if "mcapcheck" in samples and "replay_bag" in samples:
        replay = samples["replay_bag"]
        parts = []
        for name, what in (("mcapcheck", "as written"), ("mcapcheck_crc", "every CRC stored")):
            check = samples[name]
            shares = [c / r for c, r in zip(check.seconds, replay.seconds, strict=True)]
            parts.append(
                f"{check.median * 1e3:.1f} ms {what} = {check.median / replay.median:.1%} "
                f"({min(shares):.1%}..{max(shares):.1%})"
            )
        print(
            f"[{tag}] mcapcheck: {'; '.join(parts)} of replay_bag's {replay.median:.2f} s "
            "(the pass alone, over the whole replay)"
        )


def run_only(name: str, kind: str, storage: str, messages: int, runs: int) -> int:
    """Write one bag and run one variant on it ``runs`` times, untimed."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{kind}_{storage}"
        mapping_file = Path(tmp) / "real.toml"
        mapping_file.write_text(REAL_MAPPING_TEXT, encoding="utf-8")
        if kind == "real":
            write_real_bag(path, storage, messages)
            mapping = parse_mapping(tomllib.loads(REAL_MAPPING_TEXT), str(mapping_file))
            bag = BenchBag(f"{kind} {storage}", path, mapping, mapping_file, messages)
        else:
            write_small_bag(path, storage, messages)
            bag = BenchBag(f"{kind} {storage}", path, SMALL_MAPPING, None, messages)
        if storage == "mcap":
            bag = dataclasses.replace(bag, crc_copy=crc_copy(path))
        for _ in range(runs):
            VARIANTS[name][1](bag)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="a few-second smoke run")
    parser.add_argument("--messages", type=int, help="transitions per bag (default 10000)")
    parser.add_argument("--seconds", type=float, help="time budget per bag (default 15)")
    parser.add_argument("--storage", choices=("mcap", "sqlite3"), action="append")
    parser.add_argument("--bag", choices=("real", "small"), action="append")
    parser.add_argument("--no-cli", action="store_true", help="leave out the child-process run")
    parser.add_argument("--no-recording", action="store_true", help="leave out BagRecorder")
    parser.add_argument(
        "--only",
        choices=list(VARIANTS),
        help="run this variant --runs times on the first --bag/--storage, untimed (for "
        "callgrind: the difference between --runs 2 and --runs 1 is one warm run)",
    )
    parser.add_argument("--runs", type=int, default=1, help="runs of --only (default 1)")
    args = parser.parse_args(argv)
    messages = args.messages or (400 if args.quick else 10_000)
    seconds = args.seconds if args.seconds is not None else (0.0 if args.quick else 15.0)
    storages = args.storage or ["mcap", "sqlite3"]
    kinds = args.bag or ["real", "small"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"marlspec {marlspec.__version__} replay benchmark: {messages} transitions per bag; "
        f"rosbags {version('rosbags')}, Python {platform.python_version()} on "
        f"{platform.machine()}, load average {load:.2f} at the start"
    )
    if args.only is not None:
        return run_only(args.only, kinds[0], storages[0], messages, args.runs)
    with tempfile.TemporaryDirectory() as tmp:
        mapping_file = Path(tmp) / "real.toml"
        mapping_file.write_text(REAL_MAPPING_TEXT, encoding="utf-8")
        real_mapping = parse_mapping(tomllib.loads(REAL_MAPPING_TEXT), str(mapping_file))
        for kind in kinds:
            for storage in storages:
                path = Path(tmp) / f"{kind}_{storage}"
                if kind == "real":
                    write_real_bag(path, storage, messages)
                    bag = BenchBag(f"{kind} {storage}", path, real_mapping, mapping_file, messages)
                else:
                    write_small_bag(path, storage, messages)
                    bag = BenchBag(f"{kind} {storage}", path, SMALL_MAPPING, None, messages)
                if storage == "mcap":
                    bag = dataclasses.replace(bag, crc_copy=crc_copy(path))
                names = [
                    n
                    for n in VARIANTS
                    if not (n == "cli" and (args.no_cli or bag.mapping_file is None))
                    and not (n in MCAP_ONLY and bag.crc_copy is None)
                ]
                samples, rounds = measure(
                    bag, names, seconds=seconds, min_rounds=1 if args.quick else 5
                )
                report(bag.name, samples, rounds, seconds)
    if not args.no_recording:
        plain, recorded, steps = recording_cost(1 if args.quick else 10, 1 if args.quick else 5)
        print()
        print(
            f"recording: RendezvousEnv run of {steps} steps (strict validators): {plain:.1f} "
            f"us/step without, {recorded:.1f} us/step with BagRecorder (mcap) = "
            f"+{recorded - plain:.1f} us/step"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
