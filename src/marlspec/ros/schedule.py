"""Seeded fault schedules for the relay (``marlspec faults``): typed, loadable from TOML, keyed.

A :class:`FaultSchedule` is a seed and a list of :class:`FaultRule` (the first rule whose
``topic`` pattern matches a topic applies to it). Every decision about a message is a function
of ``(seed, topic, seq, kind)`` only, where ``seq`` counts the topic's messages from 0: a
counter-based generator (BLAKE2b of those four values), not a stream, so a schedule replays
identically whatever the timing and whatever the other topics carry. The Gilbert-Elliott burst
state is a chain over the topic's own sequence numbers, hence keyed the same way.

No ROS imports: the schedule is plain data, usable (and tested) without ROS 2.
"""

from __future__ import annotations

import fnmatch
import hashlib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from .config import _build

__all__ = [
    "WINDOWS_FROM",
    "Burst",
    "Decision",
    "FaultRule",
    "FaultSchedule",
    "Partition",
    "RelayConfig",
    "Stall",
    "TopicFaults",
    "keyed_uniform",
    "load_schedule",
    "schedule_from_mapping",
]


def keyed_uniform(seed: int, topic: str, seq: int, kind: str) -> float:
    """A uniform number in [0, 1) that depends on its four arguments only."""
    digest = hashlib.blake2b(
        f"{seed}\x00{topic}\x00{seq}\x00{kind}".encode(), digest_size=8
    ).digest()
    return int.from_bytes(digest, "little") / 2.0**64


MOST_SECONDS = 1e6
"""The longest time a schedule may name (about 11.6 days): far past any check's episodes, and
short of the values (``inf``, ``1e300``) that no clock, ``Condition.wait`` or stamp in
nanoseconds can take."""


def _seconds(value: float, name: str) -> None:
    if not 0 <= value <= MOST_SECONDS:  # NaN fails both
        raise ValueError(
            f"{name} must be a number of seconds from 0 to {MOST_SECONDS:g}, got {value!r}"
        )


def _probability(value: float, where: str) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{where} must be a probability in [0, 1], got {value!r}")


@dataclass(frozen=True, slots=True)
class Burst:
    """Gilbert-Elliott loss: a two-state chain (good, bad) stepped once per message."""

    good_to_bad: float = 0.0
    bad_to_good: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for name in ("good_to_bad", "bad_to_good", "loss_good", "loss_bad"):
            _probability(getattr(self, name), f"burst.{name}")


@dataclass(frozen=True, slots=True)
class Stall:
    """From the topic's message ``at`` on, hold everything for ``duration`` seconds."""

    at: int = 0
    duration: float = 0.0

    _label: ClassVar[str] = "stall"

    def __post_init__(self) -> None:
        if self.at < 0:
            raise ValueError(f"{self._label}.at must be >= 0, got {self.at}")
        _seconds(self.duration, f"{self._label}.duration")


@dataclass(frozen=True, slots=True)
class Partition(Stall):
    """From the topic's message ``at`` on, every relayed topic, both ways, drops everything for
    ``duration`` seconds."""

    _label: ClassVar[str] = "partition"


@dataclass(frozen=True, slots=True)
class FaultRule:
    """The faults of the topics matching ``topic`` (an ``fnmatch`` pattern on sim-side names).

    Attributes:
        start: the topic's messages before this one pass untouched (a warm-up).
        drop: Bernoulli loss probability per message.
        burst: Gilbert-Elliott loss on top of ``drop`` (``None``: none).
        delay: fixed extra latency, s.
        jitter: extra latency drawn uniformly in ``[0, jitter]`` s (order is kept per topic).
        duplicate: probability that a message is published twice.
        reorder: probability that a message is held back until ``1..reorder_window`` later
            messages of its topic went out (at most ``reorder_hold`` s).
        stall: hold everything of the topic for a while (``None``: never).
        partition: drop everything of every relayed topic, both ways, for a while.
        backwards: probability that a message's ``header.stamp`` is moved back by
            ``backwards_by`` s (messages without a header pass unchanged).
        crash_at: the relay exits (status 3) when the topic's message ``crash_at`` arrives.
    """

    topic: str = "*"
    start: int = 0
    drop: float = 0.0
    burst: Burst | None = None
    delay: float = 0.0
    jitter: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_window: int = 2
    reorder_hold: float = 1.0
    stall: Stall | None = None
    partition: Partition | None = None
    backwards: float = 0.0
    backwards_by: float = 1.0
    crash_at: int | None = None

    def __post_init__(self) -> None:
        if not self.topic:
            raise ValueError("rule.topic must be a non-empty pattern")
        for name in ("drop", "duplicate", "reorder", "backwards"):
            _probability(getattr(self, name), f"rule.{name}")
        for name in ("delay", "jitter", "reorder_hold", "backwards_by"):
            _seconds(getattr(self, name), f"rule.{name}")
        if self.start < 0:
            raise ValueError(f"rule.start must be >= 0, got {self.start}")
        if self.reorder_window < 1:
            raise ValueError(f"rule.reorder_window must be >= 1, got {self.reorder_window}")
        if self.crash_at is not None and self.crash_at < 0:
            raise ValueError(f"rule.crash_at must be >= 0, got {self.crash_at}")

    def matches(self, topic: str) -> bool:
        """Whether this rule applies to ``topic``."""
        return fnmatch.fnmatchcase(topic, self.topic)


@dataclass(frozen=True, slots=True)
class Decision:
    """What the relay does with one message.

    Attributes:
        seq: the message's sequence number on its topic (from 0).
        window: its number as window faults count it (``None``: before they count).
        drop: not published at all.
        copies: how many times it is published (2: duplicated).
        delay: seconds added to its departure.
        hold: how many later messages of its topic go out first (0: none; reordering).
        backwards: seconds its header stamp is moved back (0: untouched).
        crash: the relay exits instead of handling it.
    """

    seq: int
    window: int | None = None
    drop: bool = False
    copies: int = 1
    delay: float = 0.0
    hold: int = 0
    backwards: float = 0.0
    crash: bool = False


WINDOWS_FROM = ("start", "command")
"""Where the message numbers of the window faults (``stall``, ``partition``, ``crash_at``)
count from: the relay's start, or the first message it carries back (the first command)."""


@dataclass(frozen=True, slots=True)
class FaultSchedule:
    """A seed and rules (the first matching rule applies; none: the topic passes untouched).

    Attributes:
        windows_from: ``"start"``: a window fault's ``at`` (and ``crash_at``) counts each
            topic's messages from the relay's start; ``"command"``: from the first message the
            relay carries back to the graph (a connector's first command, so the first step of
            an episode, however long the reset took); before it no window fault begins.
    """

    seed: int = 0
    rule: tuple[FaultRule, ...] = field(default_factory=tuple)
    windows_from: str = "start"

    def __post_init__(self) -> None:
        if self.windows_from not in WINDOWS_FROM:
            raise ValueError(
                f"windows_from must be one of {', '.join(map(repr, WINDOWS_FROM))}, "
                f"got {self.windows_from!r}"
            )

    def rule_for(self, topic: str) -> FaultRule | None:
        """The rule that applies to ``topic``."""
        return next((r for r in self.rule if r.matches(topic)), None)

    def faults(self, topic: str) -> TopicFaults:
        """A fresh decider for ``topic`` (its sequence starts at 0; with ``windows_from =
        "command"`` its window count waits for :meth:`TopicFaults.open_windows`)."""
        opened = 0 if self.windows_from == "start" else None
        return TopicFaults(self.seed, topic, self.rule_for(topic), windows_at=opened)


class TopicFaults:
    """The decisions of one topic, message after message (not thread-safe: one per topic).

    Args:
        windows_at: the message number from which window faults count (``None``: not yet;
            :meth:`open_windows` sets it).
    """

    def __init__(
        self, seed: int, topic: str, rule: FaultRule | None, *, windows_at: int | None = 0
    ) -> None:
        self.seed = seed
        self.topic = topic
        self.rule = rule
        self.seq = 0
        self.windows_at = windows_at
        self._bad = False

    def _u(self, seq: int, kind: str) -> float:
        return keyed_uniform(self.seed, self.topic, seq, kind)

    def open_windows(self) -> None:
        """Window faults count from the topic's next message on (once; later calls keep it)."""
        if self.windows_at is None:
            self.windows_at = self.seq

    def next(self) -> Decision:
        """The decision for the topic's next message."""
        seq, self.seq = self.seq, self.seq + 1
        rule = self.rule
        window = None if self.windows_at is None else seq - self.windows_at
        if rule is None:
            return Decision(seq, window=window)
        if rule.crash_at is not None and window is not None and window >= rule.crash_at:
            return Decision(seq, window=window, crash=True)
        if seq < rule.start:
            return Decision(seq, window=window)
        drop = self._u(seq, "drop") < rule.drop
        if rule.burst is not None:
            burst = rule.burst
            flip = self._u(seq, "burst-state")
            self._bad = flip >= burst.bad_to_good if self._bad else flip < burst.good_to_bad
            loss = burst.loss_bad if self._bad else burst.loss_good
            drop = drop or self._u(seq, "burst-loss") < loss
        if drop:
            return Decision(seq, window=window, drop=True)
        copies = 2 if self._u(seq, "duplicate") < rule.duplicate else 1
        delay = rule.delay + rule.jitter * self._u(seq, "jitter")
        hold = 0
        if self._u(seq, "reorder") < rule.reorder:
            hold = 1 + int(self._u(seq, "reorder-window") * rule.reorder_window)
        backwards = rule.backwards_by if self._u(seq, "backwards") < rule.backwards else 0.0
        return Decision(
            seq, window=window, copies=copies, delay=delay, hold=hold, backwards=backwards
        )

    def stall_for(self, window: int | None) -> float | None:
        """How long the stall that begins at window message ``window`` lasts, s (``None``:
        none)."""
        return _window(self.rule.stall if self.rule is not None else None, window)

    def partition_for(self, window: int | None) -> float | None:
        """How long the partition that begins at window message ``window`` lasts, s
        (``None``: none)."""
        return _window(self.rule.partition if self.rule is not None else None, window)


def _window(window: Stall | None, at: int | None) -> float | None:
    if window is None or at is None or window.duration <= 0 or at != window.at:
        return None
    return window.duration


def schedule_from_mapping(raw: dict[str, Any]) -> FaultSchedule:
    """A :class:`FaultSchedule` from parsed TOML (keys are the field names).

    Raises:
        ValueError: for an unknown key, a value of the wrong type or out of range, naming it.
    """
    return _build(FaultSchedule, raw, "")


def load_schedule(path: str | Path) -> FaultSchedule:
    """Read a :class:`FaultSchedule` from a TOML file (``seed`` and ``[[rule]]`` tables).

    Raises:
        ValueError: for an unknown key, a value of the wrong type or out of range, naming it;
            a file that is not a regular one (a FIFO would block, ``/dev/zero`` never ends),
            larger than :data:`MOST_BYTES`, or nested past what the parser can take.
        OSError, tomllib.TOMLDecodeError: when the file cannot be read or parsed.
    """
    file = Path(path)
    if file.exists() and not file.is_file():
        raise ValueError("not a regular file (a schedule is a TOML file)")
    with file.open("rb") as handle:
        data = handle.read(MOST_BYTES + 1)
    if len(data) > MOST_BYTES:
        raise ValueError(f"larger than {MOST_BYTES} bytes: no schedule is (a few rules are)")
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError("not UTF-8 text (a schedule is a TOML file)") from None
    except RecursionError:
        raise ValueError("nested too deeply to parse (a schedule is a flat TOML file)") from None
    return schedule_from_mapping(raw)


MOST_BYTES = 1 << 20
"""The largest schedule file read (1 MiB)."""


@dataclass(frozen=True, slots=True)
class RelayConfig:
    """Which topics the relay carries and under which names.

    Attributes:
        prefix: the namespace of the connector's side: the relay publishes sim topic ``T`` as
            ``prefix + T`` and feeds ``T`` from ``prefix + T``.
        forward: sim topics carried to the connector (observations, ``/clock``).
        backward: sim topics the relay feeds from the connector (commands).
        discover: a name prefix: every other node's topic under it is carried too, forward when
            it has a publisher, backward when it has subscribers only (found at start).
        depth: history depth of the relay's subscriptions and publishers.
        ready_timeout: bound of the start-up wait for the named topics to appear, s.
        node_name: the relay node's name.
    """

    prefix: str = "/relay"
    forward: tuple[str, ...] = ()
    backward: tuple[str, ...] = ()
    discover: str = ""
    depth: int = 10
    ready_timeout: float = 10.0
    node_name: str = "marlspec_faults"

    def __post_init__(self) -> None:
        if not self.prefix.startswith("/") or self.prefix.endswith("/") or len(self.prefix) < 2:
            raise ValueError(f"prefix must look like '/relay', got {self.prefix!r}")
        for name in (*self.forward, *self.backward):
            if not name.startswith("/"):
                raise ValueError(
                    f"relayed topics are absolute names ('/robot_0/odom'), got {name!r}"
                )
        if set(self.forward) & set(self.backward):
            raise ValueError("a topic cannot be relayed both forward and backward")
        if not (self.forward or self.backward or self.discover):
            raise ValueError("nothing to relay: name forward or backward topics, or discover")
        if self.depth < 1:
            raise ValueError(f"depth must be >= 1, got {self.depth}")
        if not 0 < self.ready_timeout < math.inf:  # inf: a wait only SIGKILL ended
            raise ValueError(
                f"ready_timeout must be a positive number of seconds, got {self.ready_timeout!r}"
            )

    def relayed(self, topic: str) -> str:
        """The connector-side name of sim topic ``topic``."""
        return self.prefix + topic
