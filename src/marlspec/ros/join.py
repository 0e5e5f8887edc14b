"""An approximate-time join of several topics by stamp (pure Python, no ROS).

ROS's ``message_filters`` is not installable here, so the connector has its own policy, in the
spirit of ``message_filters.ApproximateTimeSynchronizer`` (per-topic queues, one message per
topic in a set, stamps within a slop), defined precisely so it can be tested against a
brute-force definition (``tests/test_ros_join.py``).

**The policy.** Messages of each topic arrive in non-decreasing stamp order (a message stamped
before its topic's previous one is refused, see :class:`JoinRefused`). A *set* is one message
per topic; its *spread* is its newest stamp minus its oldest. The *available* messages of a
topic are the ones that arrived after the one the last emitted set took from that topic (all of
them before the first set, and after :meth:`ApproximateTimeJoin.clear`). Of all the sets of
available messages whose spread is at most ``slop``, the join emits the **best**: the one whose
newest stamp is earliest; among those, the one whose message of topic 0, then topic 1, ... is
the latest (no later than that newest stamp), which makes it the tightest set ending then; among
equal stamps, the message that arrived first. It emits it as soon as it is **decided**: when
every topic has received a message stamped at or after the set's newest stamp, since then no
later message can make a better set. It repeats while a decided best set exists.

**What it guarantees.**

- Each message is in at most one set; a set holds exactly one message of each topic, and its
  spread is at most ``slop``.
- Sets come out in stamp order: each topic's messages in successive sets arrived in order (so
  their stamps never decrease); a message older than one already used is never used.
- A set never mixes messages from both sides of a :meth:`~ApproximateTimeJoin.clear`: clearing
  (at every reset) empties the queues.
- Latency: a set is emitted at the arrival that decides it, never later, and no set is held
  back in the hope of a tighter one that ends later (this is where it differs from ROS's
  ApproximateTime, which may wait for a tighter set; a commit-stepped connector prefers the
  earliest set within the slop).
- A topic keeps at most ``queue_size`` messages (past that its oldest is dropped, counted in
  :attr:`~ApproximateTimeJoin.dropped`). The policy above is exact while no queue overflows; a
  silent or lagging topic makes its peers' queues overflow, and then their oldest messages go.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

__all__ = ["ApproximateTimeJoin", "JoinRefused", "JoinedSet", "seconds_to_ns"]

P = TypeVar("P")


class JoinRefused(ValueError):
    """A message stamped before its topic's previous one (its topic's stamps went back)."""

    def __init__(self, topic: int, stamp: int, previous: int) -> None:
        self.topic, self.stamp, self.previous = topic, stamp, previous
        super().__init__(
            f"topic {topic}: a message stamped {stamp} ns arrived after one stamped {previous} ns"
        )


@dataclass(frozen=True, slots=True)
class _Message(Generic[P]):
    stamp: int
    arrival: int
    payload: P


@dataclass(frozen=True, slots=True)
class JoinedSet(Generic[P]):
    """One emitted set: the stamps, arrival numbers and payloads, indexed by topic."""

    stamps: tuple[int, ...]
    arrivals: tuple[int, ...]
    """The join's own arrival counter of each message (0, 1, ... since the join was made)."""
    payloads: tuple[P, ...]

    @property
    def spread(self) -> int:
        """Newest stamp minus oldest, ns."""
        return max(self.stamps) - min(self.stamps)


class ApproximateTimeJoin(Generic[P]):
    """The join of ``topics`` topics (numbered ``0 .. topics - 1``; see the module docstring).

    Args:
        topics: how many topics are joined (at least 1).
        slop: the largest spread of a set, in stamp units (nanoseconds in the connector).
        queue_size: the most messages kept per topic.
    """

    def __init__(self, topics: int, slop: int, queue_size: int = 10) -> None:
        if topics < 1:
            raise ValueError(f"a join needs at least one topic, got {topics}")
        if slop < 0:
            raise ValueError(f"slop must be >= 0, got {slop}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.topics = topics
        self.slop = slop
        self.queue_size = queue_size
        self._queues: list[deque[_Message[P]]] = [deque() for _ in range(topics)]
        self._last: list[int | None] = [None] * topics
        """The newest stamp received per topic since the last clear."""
        self._arrivals = 0
        self.dropped = 0
        """Messages dropped because their topic's queue was full."""
        self.unmatched = 0
        """Messages discarded because no set within the slop can hold them any more."""

    def clear(self) -> None:
        """Forget every queued message (a reset): no set mixes messages across this call."""
        for queue in self._queues:
            queue.clear()
        self._last = [None] * self.topics

    def offer(self, topic: int, stamp: int, payload: P) -> list[JoinedSet[P]]:
        """Add one message of ``topic``; the sets this arrival decides, in stamp order.

        Raises:
            JoinRefused: for a message stamped before its topic's previous one (not queued).
            IndexError: for a topic number out of range.
        """
        if not 0 <= topic < self.topics:
            raise IndexError(f"topic {topic} is not in 0..{self.topics - 1}")
        last = self._last[topic]
        if last is not None and stamp < last:
            raise JoinRefused(topic, stamp, last)
        self._last[topic] = stamp
        queue = self._queues[topic]
        queue.append(_Message(stamp, self._arrivals, payload))
        self._arrivals += 1
        if len(queue) > self.queue_size:
            queue.popleft()
            self.dropped += 1
        out: list[JoinedSet[P]] = []
        while (found := self._next()) is not None:
            out.append(found)
        return out

    def _next(self) -> JoinedSet[P] | None:
        queues = self._queues
        while True:
            if not all(queues):
                return None
            newest = max(q[0].stamp for q in queues)  # no set can end before this
            floor = newest - self.slop
            discarded = False
            for queue in queues:
                while queue and queue[0].stamp < floor:  # never within slop of that head
                    queue.popleft()
                    self.unmatched += 1
                    discarded = True
            if not discarded:
                break
        if not self._decided(newest):
            return None
        chosen: list[int] = []
        for queue in queues:
            best = 0
            for i, message in enumerate(queue):
                if message.stamp > newest:
                    break
                if message.stamp > queue[best].stamp:
                    best = i  # the latest stamp not after ``newest``; the first among equals
            chosen.append(best)
        picked = [queue[i] for queue, i in zip(queues, chosen, strict=True)]
        for queue, i in zip(queues, chosen, strict=True):
            for _ in range(i + 1):  # the chosen one and everything older
                queue.popleft()
        return JoinedSet(
            tuple(m.stamp for m in picked),
            tuple(m.arrival for m in picked),
            tuple(m.payload for m in picked),
        )

    def _decided(self, newest: int) -> bool:
        """Whether every topic has a message stamped at or after ``newest`` (else a later one
        could still make a better set ending at or before it)."""
        return all(last is not None and last >= newest for last in self._last)

    @property
    def queued(self) -> Sequence[int]:
        """How many messages each topic's queue holds."""
        return tuple(len(q) for q in self._queues)


def seconds_to_ns(seconds: float) -> int:
    """A slop in seconds as whole nanoseconds (``ValueError`` for a negative or infinite one)."""
    if not (math.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"slop must be a finite number of seconds >= 0, got {seconds!r}")
    return round(seconds * 1e9)
