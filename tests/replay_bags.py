"""Bags for the replay tests, written with rosbags the way other tools write them."""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from rosbags.convert.converter import convert
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from marlspec import RandomAgent, Trainer
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.replay import BagRecorder, StepDataDigest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples" / "replay"
ODOMETRY_MAPPING = EXAMPLES / "odometry.toml"

JAZZY = get_typestore(Stores.ROS2_JAZZY)
T = JAZZY.types


def _example(name: str) -> Any:
    spec = importlib.util.spec_from_file_location(f"replay_example_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_odometry(path: Path, storage: str = "sqlite3", *, seconds: float = 4.0) -> int:
    """A TurtleBot-style /odom + /tf bag (sqlite3: version 8 as ROS 2 Humble; mcap: 9)."""
    version = 8 if storage == "sqlite3" else 9
    return int(
        _example("make_odometry_bag").write_odometry_bag(
            path, storage=storage, seconds=seconds, version=version
        )
    )


def write_bag(
    path: Path,
    messages: Iterable[tuple[str, str, int, Any]],
    *,
    storage: str = "mcap",
    topics: Sequence[tuple[str, str]] = (),
    typestore: Any = JAZZY,
    msgdefs: dict[str, tuple[str, str]] | None = None,
) -> Path:
    """Write ``(topic, msgtype, log time ns, message or raw bytes)`` in the order given.

    ``topics`` declares topics that may get no message; ``msgdefs`` gives a topic's
    ``(msgdef, rihs01)`` by hand (an empty msgdef: a bag without that definition).
    """
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    messages = list(messages)
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connections: dict[str, Any] = {}
        declared = list(topics) + [(t, m) for t, m, _, _ in messages]
        for topic, msgtype in declared:
            if topic in connections:
                continue
            if msgdefs and topic in msgdefs:
                msgdef, rihs01 = msgdefs[topic]
                connections[topic] = writer.add_connection(
                    topic, msgtype, msgdef=msgdef, rihs01=rihs01
                )
            else:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=typestore)
        for topic, msgtype, stamp, message in messages:
            data = (
                message if isinstance(message, bytes) else typestore.serialize_cdr(message, msgtype)
            )
            writer.write(connections[topic], stamp, data)
    return path


X_TIMES = [1_000_000_000 + i * 100_000_000 for i in range(20)]


def x_bag(path: Path, storage: str, fmt: str = "cdr") -> Path:
    """20 CDR Float64 messages on /x (``float(i)`` at :data:`X_TIMES`), declared with the
    serialization format ``fmt``; the single storage file of the bag directory ``path``."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgtype = "std_msgs/msg/Float64"
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        x = writer.add_connection("/x", msgtype, typestore=JAZZY, serialization_format=fmt)
        for i, t in enumerate(X_TIMES):
            writer.write(x, t, JAZZY.serialize_cdr(T[msgtype](data=float(i)), msgtype))
    return next(path.glob("*.mcap" if storage == "mcap" else "*.db3"))


def to_storage(src: Path, dst: Path, storage: str) -> Path:
    """Convert a bag into the other storage with rosbags' own converter."""
    convert([src], dst, storage, 9, None, "file", None, None, [], [], [], [])
    return dst


def rewrite(src: Path, dst: Path, storage: str, *, reverse_ties: bool = False) -> Path:
    """Copy every message raw into a new single-file bag; ``reverse_ties`` writes the messages
    of each log time in reverse order (a tool that breaks ties differently)."""
    with Reader(src) as reader:
        connections = list(reader.connections)
        messages = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        kinds = {c.topic: (c.msgtype, c.msgdef.data, c.digest) for c in connections}
    if reverse_ties:
        order = sorted(range(len(messages)), key=lambda i: (messages[i][1], -i))
        messages = [messages[i] for i in order]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(dst, version=9, storage_plugin=plugin) as writer:
        out = {}
        for topic, (msgtype, msgdef, digest) in kinds.items():
            if msgdef and digest:
                out[topic] = writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=digest)
            else:
                out[topic] = writer.add_connection(topic, msgtype, typestore=JAZZY)
        for topic, stamp, data in messages:
            writer.write(out[topic], stamp, data)
    return dst


def record_run(
    path: Path,
    *,
    storage: str = "mcap",
    episodes: int = 3,
    seed: int = 0,
    chunk_steps: int = 16,
    env: Any = None,
    max_steps: int | None = None,
    callbacks: Sequence[object] = (),
) -> tuple[Any, StepDataDigest, BagRecorder]:
    """Record a seeded run of random agents; return (summary, its StepData digest, recorder)."""
    digest = StepDataDigest()
    recorder = BagRecorder(path, storage=storage, chunk_steps=chunk_steps)
    trainer = Trainer(
        env if env is not None else RendezvousEnv(max_cycles=30),
        RandomAgent(seed),
        [recorder, digest, *callbacks],
        max_steps=max_steps,
    )
    summary = trainer.run(episodes, seed=seed, raise_on_failure=False)
    return summary, digest, recorder


def pose2d(x: float, y: float, theta: float = 0.0) -> Any:
    return T["geometry_msgs/msg/Pose2D"](x=x, y=y, theta=theta)


def twist(v: float, w: float) -> Any:
    vec = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Twist"](
        linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w)
    )


def uint64(value: int) -> Any:
    return T["std_msgs/msg/UInt64"](data=value)


def float64(value: float) -> Any:
    return T["std_msgs/msg/Float64"](data=value)


def commit_bag(path: Path, commits: Sequence[int], *, storage: str = "mcap") -> Path:
    """Two robots under a commit topic: per commit, each robot's pose, then the commit; each
    robot's command and a reward between commits (robot_1's reward twice)."""
    messages: list[tuple[str, str, int, Any]] = []
    base = 5_000_000_000
    for k, commit in enumerate(commits):
        t = base + k * 50_000_000
        for r in range(2):
            messages.append((f"/robot_{r}/pose", "geometry_msgs/msg/Pose2D", t, pose2d(k + r, -k)))
        messages.append(("/commit", "std_msgs/msg/UInt64", t + 1_000, uint64(commit)))
        for r in range(2):
            messages.append(
                (f"/robot_{r}/cmd", "geometry_msgs/msg/Twist", t + 20_000_000, twist(0.1 * k, r))
            )
        messages.append(("/robot_0/reward", "std_msgs/msg/Float64", t + 30_000_000, float64(1.0)))
        messages.append(("/robot_1/reward", "std_msgs/msg/Float64", t + 30_000_000, float64(0.5)))
        messages.append(("/robot_1/reward", "std_msgs/msg/Float64", t + 31_000_000, float64(0.25)))
    return write_bag(path, messages, storage=storage)


COMMIT_MAPPING = """
version = 1

[step]
rule = "commit"
topic = "/commit"
field = "data"

[agents.robot_0]
reward = { topic = "/robot_0/reward", field = "data" }
[[agents.robot_0.observation]]
topic = "/robot_0/pose"
fields = ["x", "y", "theta"]
[[agents.robot_0.action]]
topic = "/robot_0/cmd"
fields = ["linear.x", "angular.z"]

[agents.robot_1]
reward = { topic = "/robot_1/reward", field = "data" }
[[agents.robot_1.observation]]
topic = "/robot_1/pose"
fields = ["x", "y"]
[[agents.robot_1.action]]
topic = "/robot_1/cmd"
fields = ["linear.x", "angular.z"]
"""


def mcap_records(data: bytes | bytearray, start: int = 8) -> list[tuple[int, int, int]]:
    """``(opcode, offset, body length)`` of the records of an mcap byte string from ``start``
    (the data section and the summary, up to the footer)."""
    out = []
    pos = start
    while pos + 9 <= len(data):
        op = data[pos]
        length = int.from_bytes(data[pos + 1 : pos + 9], "little")
        out.append((op, pos, length))
        if op == 0x02:
            break
        pos += 9 + length
    return out


def chunk_records_at(data: bytes | bytearray, chunk: int) -> int:
    """Where the records of the uncompressed chunk record at ``chunk`` start."""
    body = chunk + 9
    compression = int.from_bytes(data[body + 28 : body + 32], "little")
    return body + 32 + compression + 8


def store_mcap_crcs(path: Path, *, chunks: bool = True, data_section: bool = True) -> None:
    """Write the CRCs rosbags' writer leaves at zero ("not computed"), as rosbag2 writes them."""
    import zlib

    raw = bytearray(path.read_bytes())
    for op, pos, length in mcap_records(raw):
        if op == 0x06 and chunks:
            records = chunk_records_at(raw, pos)
            crc = zlib.crc32(raw[records : pos + 9 + length])
            raw[pos + 9 + 24 : pos + 9 + 28] = crc.to_bytes(4, "little")
        elif op == 0x0F:
            if data_section:
                raw[pos + 9 : pos + 13] = zlib.crc32(raw[:pos]).to_bytes(4, "little")
            break
    path.write_bytes(bytes(raw))


def first_message_payload(data: bytes | bytearray) -> tuple[int, int]:
    """``(offset, length)`` of the first message's payload in the first chunk of an mcap."""
    for op, pos, _ in mcap_records(data):
        if op == 0x06:
            inner = chunk_records_at(data, pos)
            for op2, pos2, length2 in mcap_records(data, inner):
                if op2 == 0x05:
                    return pos2 + 9 + 22, length2 - 22
    raise AssertionError("no message in a chunk")


def alter_a_message(file: Path) -> None:
    """The data section's CRC of the mcap ``file`` computed (not its chunks'), then the last
    byte of its first message changed: only that CRC says so."""
    store_mcap_crcs(file, chunks=False)
    offset, length = first_message_payload(file.read_bytes())
    raw = bytearray(file.read_bytes())
    raw[offset + length - 1] ^= 0x01
    file.write_bytes(bytes(raw))


def clauses(result: Any) -> list[str]:
    """The clause of each finding of a replay, in order."""
    return [f.clause for f in result.findings]


def mapping_file(tmp: Path, text: str, name: str = "mapping.toml") -> Path:
    """The mapping ``text`` written to ``tmp / name``."""
    path = tmp / name
    path.write_text(text, encoding="utf-8")
    return path


def driver_text(topic: str, *fields: str) -> str:
    """A mapping of ``topic``: each message a step (the driver rule), its ``fields`` observed by
    one agent."""
    return (
        f'[step]\nrule = "driver"\ntopic = "{topic}"\n[agents.robot]\n'
        f'[[agents.robot.observation]]\ntopic = "{topic}"\nfields = {list(fields)!r}\n'
    )


POSE_MAPPING = driver_text("/p", "x", "y")
"""A mapping of ``/p`` (``geometry_msgs/msg/Pose2D``): each message a step, its x and y
observed."""


LOG_TYPE = "rcl_interfaces/msg/Log"
LOG_MAPPING = """\
version = 1

[step]
rule = "driver"
topic = "/rosout"

[agents.robot]

[[agents.robot.observation]]
topic = "/rosout"
fields = ["level", "line"]
"""
"""A mapping of ``/rosout``: each message a step, its level and line observed."""


def stub_log_bag(path: Path, *, storage: str = "sqlite3", count: int = 5) -> Path:
    """A ``/rosout`` bag as rosbag2's sqlite3 ``talker`` test bag stores it: the definition of
    ``rcl_interfaces/msg/Log`` a stub (``uint8 level``), the messages full Jazzy ``Log``s (level
    20, line ``7 + i``)."""
    log, time = T[LOG_TYPE], T["builtin_interfaces/msg/Time"]
    messages = [
        (
            "/rosout",
            LOG_TYPE,
            (i + 1) * 100_000_000,
            log(
                stamp=time(sec=1000 + i, nanosec=0),
                level=20,
                name="talker",
                msg=f"Publishing: 'Hello World: {i}'",
                file="talker.cpp",
                function="operator()",
                line=7 + i,
            ),
        )
        for i in range(count)
    ]
    stub = ("uint8 level\n", "RIHS01_" + "0" * 64)
    return write_bag(path, messages, storage=storage, msgdefs={"/rosout": stub})


def log_msg_tree(root: Path) -> Path:
    """A directory tree holding the real ``rcl_interfaces/msg/Log.msg`` (from the typestore)."""
    msg = root / "rcl_interfaces" / "msg" / "Log.msg"
    msg.parent.mkdir(parents=True)
    text = JAZZY.generate_msgdef(LOG_TYPE, ros_version=2)[0].split("=" * 80)[0]
    msg.write_text(text, encoding="utf-8")
    return root
