"""The approximate-time join (``marlspec.ros.join``) against a brute-force definition of its
policy, over Hypothesis interleavings of several topics; and a mutant the property catches."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, find, given, settings
from hypothesis import strategies as st

from marlspec.ros.join import ApproximateTimeJoin, JoinedSet, JoinRefused, seconds_to_ns

pytestmark = pytest.mark.timeout(120)

Arrival = tuple[int, int]  # (topic, stamp); a reset is topic -1


@dataclass
class _Msg:
    topic: int
    stamp: int
    arrival: int


def brute_force(topics: int, slop: int, arrivals: list[Arrival]) -> list[list[tuple[int, ...]]]:
    """The policy by its definition: after each arrival, the sets emitted (as arrival numbers).

    Of every set of available messages (one per topic) whose spread is at most ``slop``, the
    best is the one ending earliest, then with the latest message of topic 0, 1, ..., then the
    earliest arrivals; it is emitted once every topic has a message stamped at or after its end.
    """
    out: list[list[tuple[int, ...]]] = []
    available: list[list[_Msg]] = [[] for _ in range(topics)]
    last: list[int | None] = [None] * topics
    count = 0
    for topic, stamp in arrivals:
        if topic < 0:
            available = [[] for _ in range(topics)]
            last = [None] * topics
            out.append([])
            continue
        available[topic].append(_Msg(topic, stamp, count))
        last[topic] = stamp
        count += 1
        emitted: list[tuple[int, ...]] = []
        while True:
            candidates = [
                combo
                for combo in itertools.product(*available)
                if max(m.stamp for m in combo) - min(m.stamp for m in combo) <= slop
            ]
            if not candidates:
                break
            best = min(
                candidates,
                key=lambda c: (
                    max(m.stamp for m in c),
                    tuple(-m.stamp for m in c),
                    tuple(m.arrival for m in c),
                ),
            )
            end = max(m.stamp for m in best)
            if not all(t is not None and t >= end for t in last):
                break
            emitted.append(tuple(m.arrival for m in best))
            for i, chosen in enumerate(best):
                available[i] = [m for m in available[i] if m.arrival > chosen.arrival]
        out.append(emitted)
    return out


def run_join(
    join: ApproximateTimeJoin[int], arrivals: list[Arrival]
) -> list[list[tuple[int, ...]]]:
    out: list[list[tuple[int, ...]]] = []
    count = 0
    for topic, stamp in arrivals:
        if topic < 0:
            join.clear()
            out.append([])
            continue
        sets = join.offer(topic, stamp, count)
        count += 1
        for found in sets:
            assert found.arrivals == found.payloads
        out.append([s.arrivals for s in sets])
    return out


@st.composite
def interleavings(draw: st.DrawFn) -> tuple[int, int, list[Arrival]]:
    """Per-topic non-decreasing stamps (ties and gaps), interleaved at random, with resets."""
    topics = draw(st.integers(1, 3))
    slop = draw(st.sampled_from([0, 1, 2, 5]))
    length = draw(st.integers(0, 18))
    stamps = [0] * topics
    arrivals: list[Arrival] = []
    for _ in range(length):
        if draw(st.integers(0, 12)) == 0:
            arrivals.append((-1, 0))
            stamps = [draw(st.integers(0, 3)) for _ in range(topics)]  # stamps may go back
            continue
        topic = draw(st.integers(0, topics - 1))
        stamps[topic] += draw(st.sampled_from([0, 1, 1, 2, 3, 7]))
        arrivals.append((topic, stamps[topic]))
    return topics, slop, arrivals


def mismatch(join_type: type[ApproximateTimeJoin[int]], case: tuple[int, int, list[Arrival]]):
    topics, slop, arrivals = case
    join = join_type(topics, slop, queue_size=len(arrivals) + 1)
    return run_join(join, arrivals) != brute_force(topics, slop, arrivals)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(interleavings())
def test_the_join_emits_exactly_the_sets_of_its_definition(case):
    topics, slop, arrivals = case
    join: ApproximateTimeJoin[int] = ApproximateTimeJoin(topics, slop, len(arrivals) + 1)
    got = run_join(join, arrivals)
    assert got == brute_force(topics, slop, arrivals)
    # the guarantees, read off the output
    stamp_of = {}
    count = 0
    epoch_of = {}
    epoch = 0
    for topic, stamp in arrivals:
        if topic < 0:
            epoch += 1
            continue
        stamp_of[count] = (topic, stamp)
        epoch_of[count] = epoch
        count += 1
    used = [a for sets in got for s in sets for a in s]
    assert len(used) == len(set(used))  # each message in at most one set
    previous: dict[int, int] = {}
    for sets in got:
        for s in sets:
            assert [stamp_of[a][0] for a in s] == list(range(topics))
            stamps = [stamp_of[a][1] for a in s]
            assert max(stamps) - min(stamps) <= slop
            assert len({epoch_of[a] for a in s}) == 1  # never across a reset
            for topic, a in enumerate(s):  # each topic's messages in arrival order
                assert a > previous.get(topic, -1)
                previous[topic] = a


class _EagerJoin(ApproximateTimeJoin[int]):
    """A mutant: emits the best set of what has arrived without waiting for it to be decided."""

    def _decided(self, newest: int) -> bool:
        return True


def test_the_property_catches_a_join_that_does_not_wait_for_its_set_to_be_decided():
    case = find(
        interleavings(),
        lambda c: mismatch(_EagerJoin, c),
        settings=settings(max_examples=2000, deadline=None, database=None),
    )
    _, _, arrivals = case
    assert arrivals  # shrunk to a small interleaving where waiting matters
    assert not mismatch(ApproximateTimeJoin, case)


def test_a_tighter_set_that_ends_later_is_not_waited_for_and_a_decided_one_is_not_held():
    join: ApproximateTimeJoin[str] = ApproximateTimeJoin(2, slop=10)
    assert join.offer(0, 0, "odom0") == []
    assert join.offer(1, 8, "scan8") == []  # odom may still bring something in (0, 8]
    (found,) = join.offer(0, 9, "odom9")  # decided: topic 0 is past 8
    assert found == JoinedSet((0, 8), (0, 1), ("odom0", "scan8"))
    assert join.queued == (1, 0)


def test_unmatchable_messages_are_discarded_and_a_full_queue_drops_its_oldest():
    join: ApproximateTimeJoin[int] = ApproximateTimeJoin(2, slop=1, queue_size=2)
    join.offer(0, 0, 0)
    join.offer(0, 1, 1)
    join.offer(0, 2, 2)  # topic 1 is silent: the queue keeps two
    assert join.dropped == 1
    assert join.queued == (2, 0)
    (found,) = join.offer(1, 2, 3)  # of topic 0's stamps 1 and 2, 2 is the tighter
    assert found.stamps == (2, 2)
    assert join.unmatched == 0


def test_stamps_that_go_back_within_a_topic_are_refused_and_a_clear_allows_them():
    join: ApproximateTimeJoin[int] = ApproximateTimeJoin(2, slop=0)
    join.offer(0, 5, 0)
    with pytest.raises(JoinRefused) as caught:
        join.offer(0, 4, 1)
    assert (caught.value.topic, caught.value.stamp, caught.value.previous) == (0, 4, 5)
    join.clear()
    assert join.offer(0, 1, 2) == []
    assert [s.payloads for s in join.offer(1, 1, 3)] == [(2, 3)]


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="at least one topic"):
        ApproximateTimeJoin(0, 0)
    with pytest.raises(ValueError, match="slop"):
        ApproximateTimeJoin(1, -1)
    with pytest.raises(ValueError, match="queue_size"):
        ApproximateTimeJoin(1, 0, queue_size=0)
    with pytest.raises(IndexError):
        ApproximateTimeJoin(1, 0).offer(1, 0, 0)
    assert seconds_to_ns(0.05) == 50_000_000
    with pytest.raises(ValueError, match="slop"):
        seconds_to_ns(float("inf"))
