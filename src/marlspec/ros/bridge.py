"""The connector's side of the ROS graph: one node in its own rclpy context.

Subscriptions turn observation messages into :class:`~marlspec.ros.task.Sample` records on the
:class:`~marlspec.ros.board.CommitBoard`; publishers send each robot's command stamped with its
target commit; a service client resets the sim. A single executor spins on a thread of its own
(``spin_once`` with a short timeout, in a loop with a stop flag), so the calling thread only ever
waits on the board's condition, bounded by the steady clock, and can never deadlock with it.

With a raw sink (a :class:`~marlspec.replay.RawTopicSink` such as the ``BagRecorder``), the
bridge records the messages as ``ros2 bag record`` would see them: observations are taken by raw
subscriptions, written to the sink in arrival order, then deserialized; each command is
serialized once, written, then published as those bytes. What the bag holds is exactly what
the env read and sent.
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import math
import os
import threading
import weakref
from collections.abc import Callable, Mapping
from operator import attrgetter
from typing import TYPE_CHECKING, Any

from marlspec._clock import Clock
from marlspec.checks.findings import Finding
from marlspec.contracts.records import AgentId

from ._deps import events_executor, load_interface, qos_profile, rclpy_module, ros_module
from .board import CommitBoard
from .commit import CommitCodec
from .config import ConnectorConfig
from .errors import CommitTimeout, RosGraphError
from .graph import GraphInspector
from .joined import RobotJoins
from .sources import ArrivalCounter, ClockTracker, build_request, commit_reader
from .task import Sample

if TYPE_CHECKING:
    from marlspec.replay.recorder import RawTopicSink

__all__ = ["Bridge"]

_SPIN_TIMEOUT = 0.05
_SERVICE_POLL = 0.02
_RETRY = 1.0
_names = itertools.count()
_open_bridges: weakref.WeakSet[Bridge] = weakref.WeakSet()


@atexit.register
def _close_open_bridges() -> None:
    """Close the bridges of envs nobody closed (a ``Trainer`` used without ``with``): an
    executor still spinning when the interpreter ends aborts the process (exit code 134)."""
    for bridge in list(_open_bridges):
        with contextlib.suppress(Exception):
            bridge.close()


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _itself(message: Any) -> Any:
    return message


def _setter(path: str) -> Callable[[Any, float], None]:
    head, _, leaf = path.rpartition(".")
    parent: Callable[[Any], Any] = attrgetter(head) if head else _itself

    def assign(message: Any, value: float) -> None:
        setattr(parent(message), leaf, value)

    return assign


class Bridge:
    """Node, subscriptions, publishers, reset client and spinning thread of one connector.

    Args:
        raw_sink: records every observation received and command sent (see the module
            docstring); ``None``: nothing is recorded.

    Raises:
        RosUnavailable: without rclpy or the configured interfaces.
        ValueError: for an interface name that is not ``pkg/msg/Type``.
        ReplayError: when the sink cannot record a configured message type.
    """

    def __init__(
        self,
        config: ConnectorConfig,
        board: CommitBoard,
        raw_sink: RawTopicSink | None = None,
    ) -> None:
        rclpy = rclpy_module()
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.config = config
        self.board = board
        self._sink = raw_sink
        from rclpy.serialization import serialize_message

        self._serialize: Callable[[Any], bytes] = serialize_message
        self.codec = CommitCodec.from_seconds(config.commit_period)
        self._observation_type = load_interface(config.observation_type)
        self._command_type = load_interface(config.command_type)
        self._prepare_requests()
        self.clock = ClockTracker() if config.commit_source == "clock" else None
        self.arrivals = ArrivalCounter() if config.commit_source == "arrival" else None
        self.joins = self._prepare_joins(raw_sink is not None)
        self._stop = threading.Event()
        self._closed = False
        self._lock = threading.Lock()
        self._context = rclpy.Context()
        rclpy.init(
            context=self._context,
            domain_id=config.domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        try:
            self.node = rclpy.create_node(
                f"{config.node_name}_{os.getpid()}_{next(_names)}",
                context=self._context,
                start_parameter_services=False,
                enable_rosout=False,
            )
            obs_qos, cmd_qos = config.observation_qos, config.command_qos
            self._obs_qos = qos_profile(obs_qos.reliability, obs_qos.durability, obs_qos.depth)
            self._cmd_qos = qos_profile(cmd_qos.reliability, cmd_qos.durability, cmd_qos.depth)
            self.observation_topics = {
                r: config.topic(config.observation_topic, r) for r in board.agents
            }
            self.command_topics = {r: config.topic(config.command_topic, r) for r in board.agents}
            if raw_sink is not None:
                self._declare_raw_topics(raw_sink)
            self._subscriptions = [
                self.node.create_subscription(
                    self._observation_type,
                    topic,
                    self._reader(robot, topic),
                    self._obs_qos,
                    raw=raw_sink is not None,
                )
                for robot, topic in self.observation_topics.items()
            ]
            if self.joins is not None:
                self._subscriptions += self.joins.subscribe(self.node)
            self._publishers = {
                robot: self.node.create_publisher(self._command_type, topic, self._cmd_qos)
                for robot, topic in self.command_topics.items()
            }
            self._create_clients()
            self._executor: Any
            if config.executor == "events":
                self._executor = events_executor(self._context)
            else:
                self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self.node)
        except BaseException:
            self._context.try_shutdown()
            raise
        self._setters = (
            _setter(config.command_fields.linear),
            _setter(config.command_fields.angular),
        )
        self._messages = {robot: self._command_type() for robot in board.agents}
        stamp = config.command_fields.stamp
        self._stamp_of: Callable[[Any], Any] | None = attrgetter(stamp) if stamp else None
        self._thread = threading.Thread(target=self._spin, name="marlspec-ros-spin", daemon=True)
        self._thread.start()
        _open_bridges.add(self)

    def _prepare_joins(self, recording: bool) -> RobotJoins | None:
        """The joins of ``joined_topics`` (``None``: none configured)."""
        config = self.config
        if not config.joined_topics:
            return None
        if recording:
            raise ValueError("a raw sink (recording) does not record joined_topics yet")
        clock, period = self.clock, self.codec.period_ns
        commit_of: Callable[[int, int], int] = self.codec.commit
        if clock is not None:  # the newest /clock time, as for the primary topic

            def commit_of(sec: int, nanosec: int) -> int:
                return clock.newest_ns // period if clock.newest_ns >= 0 else -1

        return RobotJoins(config, self.board, commit_of)

    def _prepare_requests(self) -> None:
        """The service types and requests the configuration names (checked field by field)."""
        config = self.config
        self._reset_type = load_interface(config.reset_type) if config.reset_type else None
        self._reset_request = (
            build_request(self._reset_type, config.reset_request, "reset_request")
            if self._reset_type is not None
            else None
        )
        self._calls = {
            name: (call, load_interface(call.type))
            for name, call in (("pause", config.pause), ("unpause", config.unpause))
            if call.service
        }
        self._call_requests = {
            name: build_request(kind, call.request, f"{name}.request")
            for name, (call, kind) in self._calls.items()
        }

    def _create_clients(self) -> None:
        """Service clients, the seed parameter client and the clock subscription."""
        config = self.config
        self._reset_client = (
            self.node.create_client(self._reset_type, config.reset_service)
            if self._reset_type is not None
            else None
        )
        self._seed_client, self._seed_name = self._seed_parameter_client()
        self._call_clients = {
            name: self.node.create_client(kind, call.service)
            for name, (call, kind) in self._calls.items()
        }
        if self.clock is not None:
            self._clock_subscription = self.node.create_subscription(
                load_interface("rosgraph_msgs/msg/Clock"),
                config.clock_topic,
                self.clock.on_clock,
                qos_profile("best_effort", "volatile", 10),  # matches any writer
            )

    def _seed_parameter_client(self) -> tuple[Any, str]:
        """The parameter client and parameter name the seed goes to (``None``: not sent)."""
        seed_parameter = self.config.seed_parameter
        if not seed_parameter:
            return None, ""
        set_parameters = load_interface("rcl_interfaces/srv/SetParameters")
        node_name, _, parameter = seed_parameter.rpartition(":")
        if not node_name or not parameter:
            raise ValueError(
                f"seed_parameter must look like '/node:parameter', got {seed_parameter!r}"
            )
        return self.node.create_client(set_parameters, f"{node_name}/set_parameters"), parameter

    def _declare_raw_topics(self, sink: RawTopicSink) -> None:
        config = self.config
        for topics, msgtype, qos in (
            (self.observation_topics, config.observation_type, config.observation_qos),
            (self.command_topics, config.command_type, config.command_qos),
        ):
            offered = {"reliability": qos.reliability, "durability": qos.durability}
            for topic in topics.values():
                sink.add_topic(topic, msgtype, qos=[{**offered, "depth": qos.depth}])

    # -- receiving -----------------------------------------------------------------------

    def _reader(self, robot: AgentId, topic: str) -> Callable[[Any], None]:
        fields = self.config.observation_fields
        x_of, y_of = attrgetter(fields.x), attrgetter(fields.y)
        q_of, v_of, w_of = (
            attrgetter(fields.orientation),
            attrgetter(fields.linear),
            attrgetter(fields.angular),
        )
        commit_of = commit_reader(self.config, self.codec, robot, self.clock, self.arrivals)
        offer = self.board.offer
        joins = self.joins
        clocked = self.clock is not None

        def on_observation(message: Any) -> None:
            commit = commit_of(message)
            if clocked and commit < 0:  # before the first /clock message: no commit to give it
                # (offered as commit -1, a stamps_back reset then waited for the clock to go
                # back below -1: a CommitTimeout when odometry was discovered before /clock)
                return
            sample = Sample(
                commit,
                float(x_of(message)),
                float(y_of(message)),
                _yaw(q_of(message)),
                float(v_of(message)),
                float(w_of(message)),
            )
            if joins is None:
                offer(robot, sample)
            else:
                joins.offer_primary(robot, sample, message)

        sink = self._sink
        if sink is None:
            return on_observation
        from rclpy.serialization import deserialize_message

        write, now, kind = sink.write_raw, sink.now, self._observation_type

        def on_raw(data: bytes) -> None:
            write(topic, now(), data)
            on_observation(deserialize_message(data, kind))

        return on_raw

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=_SPIN_TIMEOUT)
            except ExternalShutdownException:
                return
            except Exception as err:  # a failing callback or context: waits must not hang
                if not self._stop.is_set():
                    self.board.fail(err)
                return

    # -- sending -------------------------------------------------------------------------

    def publish(self, commands: Mapping[AgentId, tuple[float, float]], target: int) -> None:
        """Publish each robot's ``(linear, angular)`` command stamped with ``target``."""
        sec, nanosec = self.codec.stamp(target)
        set_linear, set_angular = self._setters
        sink, serialize = self._sink, self._serialize
        with self._lock:  # publish() serialises the message: one reused message per robot
            if self._closed:
                return
            for robot, (linear, angular) in commands.items():
                message = self._messages[robot]
                if self._stamp_of is not None:
                    stamp = self._stamp_of(message)
                    stamp.sec, stamp.nanosec = sec, nanosec
                set_linear(message, float(linear))
                set_angular(message, float(angular))
                if sink is None:
                    self._publishers[robot].publish(message)
                else:
                    data = serialize(message)
                    sink.write_raw(self.command_topics[robot], sink.now(), data)
                    self._publishers[robot].publish(data)

    def _call(self, client: Any, request: Any, deadline: float) -> Any:
        """Call a service and wait for its answer until ``deadline`` (``None``: no answer).

        A server that has just been discovered may not have matched the client's answer topic
        yet, and then its answer is lost. So a request unanswered for ``_RETRY`` seconds is sent
        again; the answer used is that of the newest request answered (waiting a little for it
        when an older one answers first), so a repeated reset reports the reset that counts.
        """
        while not client.service_is_ready():
            if Clock.now() >= deadline or self._stop.wait(_SERVICE_POLL):
                return None
        answered = threading.Event()
        futures: list[Any] = []
        sent_at = 0.0
        grace: float | None = None
        try:
            while True:
                answered.clear()  # before looking: an answer from now on wakes the wait below
                now = Clock.now()
                if now >= deadline or self._stop.is_set():
                    done = [f for f in futures if f.done()]
                    return done[-1].result() if done else None
                if futures and futures[-1].done():
                    return futures[-1].result()
                if any(f.done() for f in futures):  # an older request answered: wait a little
                    grace = now + _RETRY if grace is None else grace
                    if now >= grace:
                        return next(f for f in reversed(futures) if f.done()).result()
                elif not futures or now - sent_at >= _RETRY:
                    future = client.call_async(request)
                    future.add_done_callback(lambda _: answered.set())
                    futures.append(future)
                    sent_at = now
                answered.wait(min(_SPIN_TIMEOUT, max(0.0, deadline - now)))
        finally:
            for future in futures:
                if not future.done():
                    with contextlib.suppress(Exception):  # the client may be gone with the node
                        client.remove_pending_request(future)

    def reset(self, seed: int | None, timeout: float) -> int | None:
        """Send the seed, call the reset service; the commit it reports (``None``: not said).

        Raises:
            CommitTimeout: when a service does not answer within ``timeout``.
            RosGraphError: when the sim refuses the seed or reports a failed reset.
        """
        deadline = Clock.now() + timeout
        config = self.config
        if self._seed_client is not None:
            msg = ros_module("rcl_interfaces.msg")
            request = load_interface("rcl_interfaces/srv/SetParameters").Request()
            value = msg.ParameterValue(
                type=msg.ParameterType.PARAMETER_INTEGER,
                integer_value=-1 if seed is None else seed,
            )
            request.parameters = [msg.Parameter(name=self._seed_name, value=value)]
            answer = self._call(self._seed_client, request, deadline)
            if answer is None:
                raise CommitTimeout(
                    "reset",
                    timeout,
                    None,
                    {},
                    f"the parameter service of {config.seed_parameter!r} did not answer",
                )
            if not answer.results or not answer.results[0].successful:
                reason = answer.results[0].reason if answer.results else "no result"
                raise RosGraphError(
                    [
                        Finding(
                            "ROS-4",
                            f"the sim refused seed {seed} for {config.seed_parameter}: {reason}",
                        )
                    ]
                )
        if self._reset_client is None or self._reset_request is None:
            return None
        answer = self._call(self._reset_client, self._reset_request, deadline)
        if answer is None:
            raise CommitTimeout(
                "reset",
                timeout,
                None,
                {},
                f"the reset service {config.reset_service} did not answer",
            )
        if getattr(answer, "success", True) is False:
            raise RosGraphError(
                [
                    Finding(
                        "ROS-4",
                        f"{config.reset_service} reported a failed reset: "
                        f"{getattr(answer, 'message', '')!r}",
                    )
                ]
            )
        for word in str(getattr(answer, "message", "")).split():
            key, _, value = word.partition("=")
            if key == "commit" and value.lstrip("-").isdigit():
                return int(value)
        return None

    def call(self, name: str, timeout: float) -> Any:
        """Call the configured ``pause`` or ``unpause`` service; its answer.

        Raises:
            ValueError: when that service is not configured.
            CommitTimeout: when it does not answer within ``timeout``.
            RosGraphError: when it answers ``success = False``.
        """
        if name not in self._call_clients:
            raise ValueError(f"no {name} service is configured ([{name}] service and type)")
        service = self._calls[name][0].service
        answer = self._call(
            self._call_clients[name], self._call_requests[name], Clock.now() + timeout
        )
        if answer is None:
            raise CommitTimeout(name, timeout, None, {}, f"the service {service} did not answer")
        if getattr(answer, "success", True) is False:
            raise RosGraphError(
                [
                    Finding(
                        "ROS-4",
                        f"{service} answered success = false: {getattr(answer, 'message', '')!r}",
                    )
                ]
            )
        return answer

    # -- the graph -----------------------------------------------------------------------

    def await_graph(self, timeout: float, poll: Callable[[], None] | None = None) -> None:
        """Wait until the graph offers what the configuration names (see ``graph.py``).

        Raises:
            RosGraphError: at once for a definite mismatch, or with what is still missing after
                ``timeout`` seconds (ROS-4 findings naming each).
        """
        inspector = GraphInspector(
            self.node,
            self.config,
            self.observation_topics,
            self.command_topics,
            self._publishers,
            {
                self.config.reset_service: self._reset_client,
                self.config.seed_parameter: self._seed_client,
                **{self._calls[n][0].service: c for n, c in self._call_clients.items()},
            },
            {
                self.config.topic(t.topic, robot): (robot, t.type)
                for t in self.config.joined_topics
                for robot in self.board.agents
            },
        )
        inspector.await_graph(timeout, self._stop, poll)

    def describe(self) -> str:
        """What the graph offers for the observation topics (for timeout messages)."""
        silent = [t for t in self.observation_topics.values() if self.node.count_publishers(t) == 0]
        if silent:
            return f"no publisher on {', '.join(silent)} any more (did the sim exit?)"
        stats = self.board.stats
        return (
            f"every observation topic has a publisher; {stats.received} messages received, "
            f"{stats.stale} of an older commit than the target, {stats.resends} resends"
        )

    # -- shutdown ------------------------------------------------------------------------

    def close(self) -> None:
        """Stop spinning, destroy the node, shut the context down (idempotent, thread-safe)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
        finally:
            try:
                self.node.destroy_node()
            finally:
                self._context.try_shutdown()
