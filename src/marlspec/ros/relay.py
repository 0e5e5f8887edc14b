"""The fault relay node: ``marlspec faults`` or ``python -m marlspec.ros.relay``.

One process, one node (``/marlspec_faults``) between a sim and a connector. For each carried
topic it subscribes with ``raw=True`` (any message type: the bytes are republished as they came)
and publishes under the remapped name (:class:`~marlspec.ros.schedule.RelayConfig`), applying the
topic's :class:`~marlspec.ros.schedule.FaultRule`. Types and QoS are read from the graph: the
relay waits (bounded) until each named topic is there, mirrors the sim publisher's reliability
and durability on the way to the connector, and feeds the sim's subscriptions reliably.

Messages leave from one sender thread in order of their due time; per topic, order is kept
(a delay never overtakes) except for the messages the schedule reorders.

Under :class:`~marlspec.ros.faults.FaultRelay` the relay says its counts on stderr, one line
each: as it becomes ready, at once at its first fault (before the faulted message leaves it),
within 0.2 s of each later change, and, once it stopped carrying messages, its final counts
(:data:`~marlspec.ros.faults.FINAL_PREFIX`), before the node is closed.

rclpy is imported inside :class:`RelayNode`, so importing this module needs no ROS.
"""

from __future__ import annotations

import heapq
import itertools
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from marlspec.outputs import say

from ._deps import load_interface, qos_profile, rclpy_module, ros_module
from .config import _build
from .errors import SimStartError
from .faults import CRASH_NOTE, FAULT_COUNTS, FINAL_PREFIX, STATS_PREFIX
from .process import StopRequest
from .process import watch_stdin as watch_stdin_closing
from .schedule import FaultSchedule, RelayConfig, TopicFaults, schedule_from_mapping

__all__ = ["RelayNode", "main", "serve"]

_SPIN_TIMEOUT = 0.05
_SETTLE = 0.5
"""``discover``: the found topics must stay the same this long, s, before the relay starts."""
_SAY_EVERY = 0.2
"""While it runs, the relay says its counts this often (s) when they changed."""
_POLL = 0.05
"""How often the run loop looks for a signal, s (stdin closing wakes it at once)."""


class _Flag(Protocol):
    """What ends the start-up wait early (a :class:`threading.Event`, or :class:`StopRequest`)."""

    def is_set(self) -> bool: ...


@dataclass(slots=True)
class _Route:
    """One carried topic: where it comes from, where it goes, and its decisions."""

    key: str
    """The sim-side name (what the schedule's patterns match)."""
    source: str
    target: str
    type_name: str
    faults: TopicFaults
    message_type: Any = None
    back: bool = False
    """Carried back to the graph (a command topic)."""
    publisher: Any = None
    last_due: float = 0.0
    stalled_until: float = 0.0
    held: list[list[Any]] = field(default_factory=list)
    """Reordered messages: ``[later messages still to go first, deadline, data]``."""
    stats: dict[str, int] = field(
        default_factory=lambda: {
            "in": 0,
            "out": 0,
            "dropped": 0,
            "duplicated": 0,
            "held": 0,
            "partitioned": 0,
            "delayed": 0,
            "backdated": 0,
            "stalled": 0,
        }
    )


class RelayNode:
    """The relay's node, its spinning thread and its sender thread.

    Args:
        config: what to carry.
        schedule: the faults.
        domain_id: the ROS domain (``None``: ``ROS_DOMAIN_ID``).
        stopping: set (by a signal, stdin closing) to end the start-up wait early.
        report: where the counts lines go (:meth:`say_counts`; :func:`serve` gives stderr, for
            :class:`~marlspec.ros.faults.FaultRelay`); ``None``: nowhere.

    Raises:
        SimStartError: when a named topic does not appear within ``config.ready_timeout``.
    """

    def __init__(
        self,
        config: RelayConfig,
        schedule: FaultSchedule,
        *,
        domain_id: int | None = None,
        stopping: _Flag | None = None,
        report: Callable[[str], None] | None = None,
    ) -> None:
        rclpy = rclpy_module()
        self._stopping: _Flag = stopping or threading.Event()
        from rclpy.signals import SignalHandlerOptions

        self._report = report
        self._said: dict[str, dict[str, int]] | None = None
        """The counts the last line said."""
        self._fired = False
        """Whether a fault touched a message yet (the first one is said at once)."""
        self._halted = False

        self.config = config
        self.schedule = schedule
        self._cond = threading.Condition()
        self._heap: list[tuple[float, int, _Route, bytes]] = []
        self._order = itertools.count()
        self._stop = threading.Event()
        self._routes: list[_Route] = []
        self._partitioned_until = 0.0
        """Until then (monotonic s) every route drops everything (a partition fault)."""
        self._context = rclpy.Context()
        rclpy.init(
            context=self._context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        try:
            self.node = rclpy.create_node(config.node_name, context=self._context)
            # every entity exists before the executor has the node: adding subscriptions to an
            # EventsExecutor spinning in another thread is a race (the graph queries need no spin)
            self._connect()
            # the single-threaded executor, spun with a timeout (the events executor's spin
            # burns a core while idle); a relay carries tens of messages per second, which the
            # Python executor keeps up with. (The SIGABRT once blamed on the events executor
            # was the stdin watcher's abort at exit: process.watch_stdin.)
            self._executor = ros_module("rclpy.executors").SingleThreadedExecutor(
                context=self._context
            )
            self._executor.add_node(self.node)
            self._spinner = threading.Thread(
                target=self._spin, name="marlspec-relay-spin", daemon=True
            )
            self._spinner.start()
        except BaseException:
            self.close()
            raise
        self._sender = threading.Thread(target=self._send, name="marlspec-relay-send", daemon=True)
        self._sender.start()

    # -- start-up ------------------------------------------------------------------------

    def _others(self, infos: Sequence[Any]) -> list[Any]:
        me = self.node.get_name()
        return [i for i in infos if i.node_name != me]

    def _discovered(self) -> tuple[list[str], list[str]]:
        prefix, relayed = self.config.discover, self.config.prefix + "/"
        forward: list[str] = []
        backward: list[str] = []
        for name, _ in self.node.get_topic_names_and_types():
            if not name.startswith(prefix) or name.startswith(relayed):
                continue
            if self._others(self.node.get_publishers_info_by_topic(name)):
                forward.append(name)
            elif self._others(self.node.get_subscriptions_info_by_topic(name)):
                backward.append(name)
        return forward, backward

    def _connect(self) -> None:
        """Wait (bounded) for every named topic, then subscribe and publish each."""
        config = self.config
        forward, backward = list(config.forward), list(config.backward)
        deadline = time.monotonic() + config.ready_timeout
        gate = threading.Event()
        settled_at, seen = time.monotonic(), 0
        while True:
            if config.discover:  # take what is there once it stopped growing for _SETTLE s
                found_f, found_b = self._discovered()
                forward += [t for t in found_f if t not in forward and t not in backward]
                backward += [t for t in found_b if t not in forward and t not in backward]
                if len(forward) + len(backward) != seen:
                    settled_at, seen = time.monotonic(), len(forward) + len(backward)
            settled = not config.discover or time.monotonic() - settled_at >= _SETTLE
            missing = [t for t in forward if not self._others(self._publishers(t))]
            missing += [t for t in backward if not self._others(self._subscribers(t))]
            # the types after the peers, and a topic without one is still missing: read before,
            # a peer discovered in between left its topic untyped, a KeyError in _add_route
            # (seen: "the fault relay exited (1) before it was ready; ... KeyError:
            # '/robot_0/cmd_vel'", which used to be the SIGABRT at exit, docs/ros2.md)
            types = dict(self.node.get_topic_names_and_types())
            missing += [t for t in (*forward, *backward) if t not in types and t not in missing]
            if not missing and (forward or backward) and settled:
                break
            if self._stopping.is_set():
                raise SimStartError("stopped before the relay was ready")
            if time.monotonic() >= deadline:
                what = ", ".join(missing) or f"no topic under {config.discover!r}"
                raise SimStartError(
                    f"the relay found no peer for {what} within {config.ready_timeout:g} s"
                )
            gate.wait(0.05)
        for topic in forward:
            self._add_route(topic, topic, config.relayed(topic), types, forward=True)
        for topic in backward:
            self._add_route(topic, config.relayed(topic), topic, types, forward=False)
        if self.schedule.windows_from == "command" and not backward:
            raise SimStartError(
                "the schedule's windows_from = 'command' counts window faults from the first "
                "command the relay carries back, but it carries no topic back (name command "
                "topics, or use windows_from = 'start')"
            )

    def _publishers(self, topic: str) -> list[Any]:
        return list(self.node.get_publishers_info_by_topic(topic))

    def _subscribers(self, topic: str) -> list[Any]:
        return list(self.node.get_subscriptions_info_by_topic(topic))

    def _add_route(
        self, key: str, source: str, target: str, types: dict[str, list[str]], *, forward: bool
    ) -> None:
        qos = ros_module("rclpy.qos")
        type_name = types[key][0]
        message_type = load_interface(type_name)
        depth = self.config.depth
        if forward:  # mirror what the sim offers, both ways
            offered = self._others(self._publishers(key))[0].qos_profile
            reliable = offered.reliability == qos.ReliabilityPolicy.RELIABLE
            latched = offered.durability == qos.DurabilityPolicy.TRANSIENT_LOCAL
            profile = qos_profile(
                "reliable" if reliable else "best_effort",
                "transient_local" if latched else "volatile",
                depth,
            )
            sub_profile = pub_profile = profile
        else:  # take any reliable connector publisher; offer what the sim's readers ask
            asked = self._others(self._subscribers(key))
            latched = any(
                i.qos_profile.durability == qos.DurabilityPolicy.TRANSIENT_LOCAL for i in asked
            )
            sub_profile = qos_profile("reliable", "volatile", depth)
            pub_profile = qos_profile(
                "reliable", "transient_local" if latched else "volatile", depth
            )
        route = _Route(
            key, source, target, type_name, self.schedule.faults(key), message_type, not forward
        )
        route.publisher = self.node.create_publisher(message_type, target, pub_profile)
        self.node.create_subscription(
            message_type, source, self._on_message(route), sub_profile, raw=True
        )
        self._routes.append(route)

    @property
    def routes(self) -> list[tuple[str, str, str]]:
        """``(source, target, type)`` of each carried topic."""
        return [(r.source, r.target, r.type_name) for r in self._routes]

    # -- messages ------------------------------------------------------------------------

    def _on_message(self, route: _Route) -> Any:
        def on_message(data: bytes) -> None:
            with self._cond:
                if self._stop.is_set():  # halted: nothing more is carried or counted
                    return
                self._take(route, data, time.monotonic())
                # the first fault is said before its message can leave (the sender waits for
                # the lock), so a count of 0 read after a step means no fault had met it
                self._note_fired(route)
                self._cond.notify()

        return on_message

    def _take(self, route: _Route, data: bytes, now: float) -> None:
        """Count ``data`` in, decide its faults and queue what is to leave (under the lock)."""
        route.stats["in"] += 1
        if route.back and route.faults.windows_at is None:  # the first command
            # opens every topic's window count (once: then this route's is open too)
            for other in self._routes:
                other.faults.open_windows()
        decision = route.faults.next()
        if decision.crash:
            self._crash(route, decision.seq)
        stall = route.faults.stall_for(decision.window)
        if stall is not None:
            route.stalled_until = now + stall
        partition = route.faults.partition_for(decision.window)
        if partition is not None:
            self._partitioned_until = now + partition
        if now < self._partitioned_until:
            route.stats["partitioned"] += 1
            return
        if decision.drop:
            route.stats["dropped"] += 1
            return
        if decision.backwards:
            data = _stamped_back(route.message_type, data, decision.backwards)
            route.stats["backdated"] += 1
        if route.stalled_until > now:
            route.stats["stalled"] += 1
        if decision.hold:
            rule = route.faults.rule
            hold_for = rule.reorder_hold if rule is not None else 0.0
            route.held.append([decision.hold, max(now, route.stalled_until) + hold_for, data])
            route.stats["held"] += 1
            return
        if decision.delay > 0:
            route.stats["delayed"] += 1
        due = max(now + decision.delay, route.last_due, route.stalled_until)
        route.last_due = due
        for _ in range(decision.copies):
            heapq.heappush(self._heap, (due, next(self._order), route, data))
        if decision.copies > 1:
            route.stats["duplicated"] += 1

    def _note_fired(self, route: _Route) -> None:
        """At ``route``'s first fault, say the counts at once (under the lock)."""
        if not self._fired and any(route.stats[k] for k in FAULT_COUNTS):
            self._fired = True
            self._say()

    def _crash(self, route: _Route, seq: int) -> None:
        say(f"marlspec faults: {CRASH_NOTE} {seq} of {route.key}")
        os._exit(3)

    def _next_event(self) -> float | None:
        times = [self._heap[0][0]] if self._heap else []
        times += [h[1] for r in self._routes for h in r.held]
        return min(times) if times else None

    def _send(self) -> None:
        """Publish messages at their due times (and reordered ones after their successors)."""
        while True:
            with self._cond:
                while not self._stop.is_set():
                    due = self._next_event()
                    if due is not None and due <= time.monotonic():
                        break
                    self._cond.wait(None if due is None else due - time.monotonic())
                if self._stop.is_set():
                    return
                out: list[tuple[_Route, bytes]] = []
                now = time.monotonic()
                if self._heap and self._heap[0][0] <= now:
                    _, _, route, data = heapq.heappop(self._heap)
                    out.append((route, data))
                    for held in route.held:
                        held[0] -= 1
                for route in self._routes:
                    ready = [h for h in route.held if h[0] <= 0 or h[1] <= now]
                    route.held = [h for h in route.held if h not in ready]
                    out += [(route, h[2]) for h in ready]
                if now < self._partitioned_until:  # what was on its way when it began is lost
                    for route, _ in out:
                        route.stats["partitioned"] += 1
                        self._note_fired(route)
                    out = []
                for route, _ in out:
                    route.stats["out"] += 1
            for route, data in out:
                route.publisher.publish(data)

    # -- threads and lifecycle -----------------------------------------------------------

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=_SPIN_TIMEOUT)
            except ExternalShutdownException:
                return
            except Exception as err:
                say(f"marlspec faults: executor failed: {err!r}")
                self._stop.set()
                return

    @property
    def stopped(self) -> bool:
        """Whether the relay stopped (closed, or its executor failed)."""
        return self._stop.is_set()

    def stats(self) -> dict[str, dict[str, int]]:
        """Per sim-side topic: messages in, out, and those each kind of fault touched (dropped,
        duplicated, held back, partitioned, delayed, backdated, stalled)."""
        with self._cond:
            return {r.key: dict(r.stats) for r in self._routes}

    def say_counts(self) -> None:
        """Give ``report`` a line of the counts (:data:`~marlspec.ros.faults.STATS_PREFIX` and
        the JSON of :meth:`stats`) unless the last line said the same."""
        with self._cond:
            self._say()

    def _say(self, *, final: bool = False) -> None:
        """:meth:`say_counts` under the lock (which keeps the lines in the counts' order)."""
        if self._report is None:
            return
        stats = {r.key: dict(r.stats) for r in self._routes}
        if final or stats != self._said:
            self._said = stats
            self._report((FINAL_PREFIX if final else STATS_PREFIX) + json.dumps(stats))

    def halt(self) -> None:
        """Stop carrying and counting messages, and give ``report`` the final counts
        (:data:`~marlspec.ros.faults.FINAL_PREFIX`) at once (idempotent). :meth:`close` then
        ends the threads and the node, which may take seconds: the final line comes first."""
        with self._cond:
            if self._halted:
                return
            self._halted = True
            self._stop.set()
            self._cond.notify_all()
            self._say(final=True)

    def close(self) -> None:
        """Stop the threads, destroy the node, shut the context down (idempotent)."""
        if self._stop.is_set() and not self._context.ok():
            return
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for name in ("_spinner", "_sender"):
            thread = getattr(self, name, None)
            if thread is not None and thread.is_alive():
                thread.join(timeout=2.0)
        executor = getattr(self, "_executor", None)
        if executor is not None:
            try:
                executor.shutdown(timeout_sec=1.0)
            except TypeError:  # pragma: no cover - EventsExecutor.shutdown() takes no timeout
                executor.shutdown()
        node = getattr(self, "node", None)
        if node is not None:
            node.destroy_node()
        self._context.try_shutdown()


def _stamped_back(message_type: Any, data: bytes, seconds: float) -> bytes:
    """``data`` with its ``header.stamp`` moved ``seconds`` back (no header: unchanged)."""
    serialization = ros_module("rclpy.serialization")
    message = serialization.deserialize_message(data, message_type)
    header = getattr(message, "header", None)
    if header is None:
        return data
    stamp = header.stamp
    nanoseconds = max(0, stamp.sec * 1_000_000_000 + stamp.nanosec - round(seconds * 1e9))
    stamp.sec, stamp.nanosec = divmod(nanoseconds, 1_000_000_000)
    return bytes(serialization.serialize_message(message))


def serve(
    config: RelayConfig,
    schedule: FaultSchedule,
    *,
    announce: bool = False,
    watch_stdin: bool = False,
) -> int:
    """Run the relay in the foreground until SIGINT or SIGTERM (or stdin closing).

    Returns:
        0 after a clean stop, 1 when the executor failed, 2 when a named topic never appeared,
        ``128 + N`` after signal N during the wait for the topics.
    """
    stopping = StopRequest()
    signals = (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, stopping.on_signal) for s in signals}
    if watch_stdin:
        watch_stdin_closing(stopping.closed, "marlspec-relay-stdin")
    relay: RelayNode | None = None
    try:
        try:
            relay = RelayNode(config, schedule, stopping=stopping, report=say if announce else None)
        except SimStartError as err:
            if stopping.caught:  # Ctrl-C or SIGTERM during the topic wait: ended by it, at once
                signum = stopping.caught[0]
                word = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"
                say(f"marlspec faults: {word}")
                return 128 + signum
            say(f"marlspec faults: {err}")
            return 2
        routes = "; ".join(f"{s} -> {t} ({ty})" for s, t, ty in relay.routes)
        if announce:
            relay.say_counts()  # before the ready line: from then on there is a count to read
            sys.stdout.write(f"marlspec-faults ready pid={os.getpid()} routes={routes}\n")
            sys.stdout.flush()
        else:
            say(f"marlspec faults: {routes} (Ctrl-C stops)")
        next_say = time.monotonic() + _SAY_EVERY
        while not stopping.wait(_POLL):
            if relay.stopped:
                return 1
            if time.monotonic() >= next_say:  # a relay killed before a clean stop still told
                relay.say_counts()
                next_say = time.monotonic() + _SAY_EVERY
        return 0
    finally:
        if relay is not None:
            relay.halt()  # the final counts, said before close(), which may not end in time
            relay.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def decode_arguments(relay_json: str, schedule_json: str) -> tuple[RelayConfig, FaultSchedule]:
    """The relay configuration and schedule from their JSON forms (what the parent passes).

    Raises:
        ValueError: for a value out of range or of the wrong type, naming it.
    """
    return _build(RelayConfig, json.loads(relay_json), "relay"), schedule_from_mapping(
        json.loads(schedule_json)
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m marlspec.ros.relay`` (the options of ``marlspec faults``)."""
    import argparse

    from .errors import RosUnavailable
    from .faults import add_faults_arguments, relay_arguments

    parser = argparse.ArgumentParser(prog="python -m marlspec.ros.relay")
    add_faults_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config, schedule = relay_arguments(args)
    except (ValueError, OSError) as err:
        say(f"marlspec faults: {err}")
        return 2
    try:
        return serve(config, schedule, announce=args.announce, watch_stdin=args.watch_stdin)
    except RosUnavailable as err:
        say(f"marlspec faults: {err}")
        return 2


if __name__ == "__main__":
    sys.exit(main())
