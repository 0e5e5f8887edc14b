"""Several topics per robot: their configuration, and the per-robot join feeding the board.

A robot's observation is its primary topic (``observation_topic``: the pose the task reads)
plus the fields of each ``joined_topics`` entry (a laser scan, say), joined by stamp with the
approximate-time policy of :mod:`marlspec.ros.join`. No rclpy here: the bridge hands over each
message with its stamp, and this module turns emitted sets into one
:class:`~marlspec.ros.task.Sample` per set.

**The commit of a joined set** is the lowest commit of its messages, each read by the
configured commit source (``stamp`` or ``clock``): a set answers a step's target commit only
when every message in it is of that commit or later, so no message in a transition is stale.
**Resets**: each topic of each robot is its own *stream* on the
:class:`~marlspec.ros.board.CommitBoard`, gated by the reset protocol one by one (a late
pre-reset laser scan is dropped as the pre-reset odometry is), and the joins are cleared when
the board starts an episode, under the board's lock, so a set never mixes messages across a
reset. Commits of one stream going back are ROS-2, as for single-topic robots.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from operator import attrgetter
from typing import TYPE_CHECKING, Any, NamedTuple

from marlspec.contracts.records import AgentId

from ._deps import load_interface, qos_profile
from .join import ApproximateTimeJoin, JoinedSet, seconds_to_ns

if TYPE_CHECKING:
    from .board import CommitBoard
    from .config import ConnectorConfig, QosConfig
    from .task import Sample

__all__ = ["FieldPath", "JoinConfig", "JoinedTopic", "RobotJoins", "parse_field"]

_FIELD = re.compile(r"([A-Za-z_][A-Za-z0-9_.]*)(?:\[(\d+)(?::(\d+))?\])?")


class FieldPath(NamedTuple):
    """One configured field: an attribute path, and for a sequence the items read."""

    path: str
    start: int | None
    stop: int | None

    @property
    def size(self) -> int:
        """How many numbers the field contributes."""
        if self.start is None:
            return 1
        return 1 if self.stop is None else self.stop - self.start


def parse_field(text: str) -> FieldPath:
    """``"range_max"`` (a number), ``"ranges[2]"`` (one item) or ``"ranges[0:4]"`` (items 0-3).

    Raises:
        ValueError: for anything else, or an empty slice.
    """
    match = _FIELD.fullmatch(text)
    if match is None or ".." in text or text.endswith("."):
        raise ValueError(
            f"a joined field is an attribute path, optionally with [i] or [start:stop], such "
            f"as 'ranges[0:4]'; got {text!r}"
        )
    path, start, stop = match.groups()
    found = FieldPath(
        path, None if start is None else int(start), None if stop is None else int(stop)
    )
    if found.size < 1:
        raise ValueError(f"the slice of {text!r} is empty")
    return found


@dataclass(frozen=True, slots=True)
class JoinedTopic:
    """A further topic of every robot whose fields are part of its observation."""

    topic: str
    """May contain ``{robot}`` (``"/{robot}/scan"``)."""
    type: str
    """A message type such as ``sensor_msgs/msg/LaserScan``."""
    fields: tuple[str, ...]
    """What is read, in order: attribute paths, ``[i]`` or ``[start:stop]`` for sequences."""
    stamp: str = "header.stamp"
    """The ``builtin_interfaces/Time`` the join matches on."""
    scale: float = 1.0
    """The built-in task divides these values by it (then clips to [-1, 1])."""
    qos: QosConfig | None = None
    """``None``: the ROS default (reliable, volatile, depth 10)."""

    def __post_init__(self) -> None:
        if not self.topic or not self.type:
            raise ValueError("a joined topic needs a topic and a type")
        if not self.fields:
            raise ValueError(f"joined topic {self.topic}: fields must name at least one field")
        for text in self.fields:
            parse_field(text)
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"joined topic {self.topic}: scale must be > 0, got {self.scale}")

    @property
    def size(self) -> int:
        """How many numbers the topic adds to an observation."""
        return sum(parse_field(f).size for f in self.fields)


@dataclass(frozen=True, slots=True)
class JoinConfig:
    """The approximate-time join of a robot's topics (``[join]`` in TOML)."""

    slop: float = 0.05
    """The largest spread of the stamps of one set, s."""
    queue_size: int = 10
    """The most messages kept per topic and robot while a set is undecided."""

    def __post_init__(self) -> None:
        seconds_to_ns(self.slop)
        if self.queue_size < 1:
            raise ValueError(f"join.queue_size must be >= 1, got {self.queue_size}")


def _reader(fields: Sequence[str], topic: str) -> Callable[[Any], tuple[float, ...]]:
    parsed = [(parse_field(f), attrgetter(parse_field(f).path), f) for f in fields]

    def read(message: Any) -> tuple[float, ...]:
        values: list[float] = []
        for spec, get, text in parsed:
            value = get(message)
            if spec.start is None:
                values.append(float(value))
                continue
            stop = spec.start + 1 if spec.stop is None else spec.stop
            if len(value) < stop:
                raise ValueError(
                    f"{topic}: field {text} reads {spec.size} item(s), the message has {len(value)}"
                )
            values += (float(v) for v in value[spec.start : stop])
        return tuple(values)

    return read


class _Part(NamedTuple):
    commit: int
    values: tuple[float, ...]
    sample: Sample | None


@dataclass(slots=True)
class _Robot:
    join: ApproximateTimeJoin[_Part]
    streams: tuple[str, ...]
    readers: tuple[Callable[[Any], tuple[float, ...]], ...]
    stamps: tuple[Callable[[Any], Any], ...]
    sets: int = field(default=0)


def _as_sample(found: JoinedSet[_Part]) -> Sample:
    base = found.payloads[0].sample
    if base is None:  # pragma: no cover - topic 0 is always the primary
        raise RuntimeError("a joined set without its primary message")
    extras: tuple[float, ...] = ()
    for part in found.payloads[1:]:
        extras += part.values
    return base._replace(commit=min(p.commit for p in found.payloads), extras=extras)


class RobotJoins:
    """The joins of every robot, offering each message as a stream of the board.

    Args:
        config: the connector configuration (its ``joined_topics`` and ``join``).
        board: the commit board; the joins are cleared whenever it starts an episode.
        commit_of: the commit of a message of a joined topic, from its stamp (``sec``,
            ``nanosec``) as the configured commit source reads it.
    """

    def __init__(
        self,
        config: ConnectorConfig,
        board: CommitBoard,
        commit_of: Callable[[int, int], int],
    ) -> None:
        self.config = config
        self.board = board
        self._commit_of = commit_of
        slop = seconds_to_ns(config.join.slop)
        primary_stamp = attrgetter(config.observation_fields.stamp)
        self._robots = {
            robot: _Robot(
                ApproximateTimeJoin(1 + len(config.joined_topics), slop, config.join.queue_size),
                (
                    config.topic(config.observation_topic, robot),
                    *(config.topic(t.topic, robot) for t in config.joined_topics),
                ),
                tuple(
                    _reader(t.fields, config.topic(t.topic, robot)) for t in config.joined_topics
                ),
                (primary_stamp, *(attrgetter(t.stamp) for t in config.joined_topics)),
            )
            for robot in board.agents
        }
        board.on_epoch(self.clear)

    def topics(self, robot: AgentId) -> tuple[str, ...]:
        """The primary topic of ``robot``, then its joined topics."""
        return self._robots[robot].streams

    def clear(self) -> None:
        """Empty every join (the board calls it, under its lock, when an episode starts)."""
        for robot in self._robots.values():
            robot.join.clear()

    def _offer(self, robot: AgentId, index: int, message: Any, part: _Part) -> None:
        state = self._robots[robot]
        stamp = state.stamps[index](message)
        stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec

        def join() -> list[Sample]:
            return [_as_sample(s) for s in state.join.offer(index, stamp_ns, part)]

        self.board.offer_part(robot, state.streams[index], part.commit, join)

    def offer_primary(self, robot: AgentId, sample: Sample, message: Any) -> None:
        """A message of ``robot``'s primary topic, read as ``sample``."""
        self._offer(robot, 0, message, _Part(sample.commit, (), sample))

    def offer_joined(self, robot: AgentId, index: int, message: Any) -> None:
        """A message of ``robot``'s joined topic ``index`` (0: the first joined topic)."""
        state = self._robots[robot]
        values = state.readers[index](message)
        stamp = state.stamps[index + 1](message)
        commit = self._commit_of(stamp.sec, stamp.nanosec)
        self._offer(robot, index + 1, message, _Part(commit, values, None))

    def subscribe(self, node: Any) -> list[Any]:
        """One subscription of ``node`` per robot and joined topic (rclpy is the node's)."""
        subscriptions = []
        for index, joined in enumerate(self.config.joined_topics):
            kind = load_interface(joined.type)
            qos = joined.qos
            profile = (
                qos_profile("reliable", "volatile", 10)  # the ROS default
                if qos is None
                else qos_profile(qos.reliability, qos.durability, qos.depth)
            )
            for robot in self._robots:
                subscriptions.append(
                    node.create_subscription(
                        kind,
                        self.config.topic(joined.topic, robot),
                        self._on_message(robot, index),
                        profile,
                    )
                )
        return subscriptions

    def _on_message(self, robot: AgentId, index: int) -> Callable[[Any], None]:
        def on_message(message: Any) -> None:
            self.offer_joined(robot, index, message)

        return on_message

    def stats(self) -> dict[AgentId, tuple[int, int]]:
        """Per robot: messages dropped from a full queue, and discarded as unmatchable."""
        return {r: (s.join.dropped, s.join.unmatched) for r, s in self._robots.items()}
