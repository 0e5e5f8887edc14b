"""The built-in multi-robot sim node: ``marlspec sim`` or ``python -m marlspec.ros.sim``.

One process, one node (``/marlspec_sim`` by default):

- subscribes ``/<robot>/cmd_vel`` (``geometry_msgs/TwistStamped``; the header stamp is the
  commit the command is meant for, as ``target * dt``);
- at each commit (a steady-clock tick at ``rate`` Hz, or in lockstep as soon as every robot has
  a command for the next commit) applies each robot's newest command whose target has come,
  integrates, increments the commit index and publishes ``/<robot>/odom`` (``nav_msgs/Odometry``
  stamped ``commit * dt``);
- serves ``/<node>/reset`` (``std_srvs/Trigger``: new seeded placement, one commit, answers
  ``commit=K``; the seed is the node's ``seed`` parameter, ``-1`` for a fresh random one) and
  ``/<node>/pause`` (``std_srvs/SetBool``).

With ``style = "gazebo"`` (``marlspec sim --style gazebo``) the same node offers a ros_gz
bridge layout instead: ``/model/<robot>/cmd_vel`` (plain ``Twist``, for the next commit),
``/model/<robot>/odometry`` (volatile, stamped with sim time), ``/clock`` and an ``Empty``
``/reset_simulation`` that restarts sim time at 0.

With ``scan_rate > 0`` (``--scan-rate``) each robot also publishes a ``sensor_msgs/LaserScan``
on ``/<robot>/scan`` (``/model/<robot>/scan``) at that wall-clock rate: four ranges to the walls,
stamped with the commit current when the scan is taken, after ``scan_latency``.

rclpy is imported inside :func:`serve`, so importing this module needs no ROS.
"""

from __future__ import annotations

import heapq
import math
import os
import random
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from marlspec.outputs import say

from ._deps import events_executor, load_interface, qos_profile, rclpy_module
from .commit import CommitCodec
from .kinematics import Arena, Pose
from .process import StopRequest
from .process import watch_stdin as watch_stdin_closing
from .scan import fill_scan
from .simconfig import SimConfig

__all__ = ["SimNode", "main", "serve"]

_SPIN_TIMEOUT = 0.05


class _Delayed:
    """Publishes messages at their due times on a thread of its own (order kept per robot)."""

    def __init__(self, latency: float, jitter: float, seed: int | None) -> None:
        self._latency = latency
        self._jitter = jitter
        self._rng = random.Random(seed)  # noqa: S311 - latency noise, not secrets
        self._heap: list[tuple[float, int, Any, Any]] = []
        self._last_due: dict[int, float] = {}
        self._seq = 0
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="marlspec-sim-delay", daemon=True)
        self._thread.start()

    def put(self, key: int, publisher: Any, message: Any) -> None:
        now = time.monotonic()
        with self._cond:
            due = now + self._latency + self._rng.uniform(0.0, self._jitter)
            due = max(due, self._last_due.get(key, 0.0))
            self._last_due[key] = due
            self._seq += 1
            heapq.heappush(self._heap, (due, self._seq, publisher, message))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stop and (not self._heap or self._heap[0][0] > time.monotonic()):
                    wait = self._heap[0][0] - time.monotonic() if self._heap else None
                    self._cond.wait(wait)
                if self._stop:
                    return
                _, _, publisher, message = heapq.heappop(self._heap)
            publisher.publish(message)

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout=2.0)


class SimNode:
    """The sim's node, its ticking thread and its spinning thread.

    Args:
        config: the sim configuration.
        domain_id: the ROS domain (``None``: ``ROS_DOMAIN_ID``).

    ``start()`` begins spinning and committing; ``close()`` stops everything and shuts the
    node's own rclpy context down (idempotent).
    """

    def __init__(self, config: SimConfig, *, domain_id: int | None = None) -> None:
        rclpy = rclpy_module()
        from rclpy.signals import SignalHandlerOptions

        self.config = config
        self.codec = CommitCodec.from_seconds(config.period)
        self._dt = self.codec.period_ns / 1e9
        self.commit = 0
        self.paused = False
        self._names = config.robot_names
        self._index = {name: i for i, name in enumerate(self._names)}
        self._arena = Arena(config.robots, config.arena_size)
        self._arena.reset(np.random.default_rng(config.seed))
        self._pending: list[list[tuple[int, float, float]]] = [[] for _ in self._names]
        self._applied = [(0.0, 0.0)] * config.robots
        self._floor = 0
        self._next_tick = 0.0
        self._cond = threading.Condition()
        self._publish_lock = threading.Lock()
        self._stop = threading.Event()
        self._silent = frozenset(self._index[r] for r in config.faults.silent if r in self._index)

        self._odometry = load_interface("nav_msgs/msg/Odometry")
        self._messages = [self._odometry() for _ in self._names]
        self._frames = [f"{name}/base_footprint" for name in self._names]
        self._clock_type = (
            load_interface("rosgraph_msgs/msg/Clock") if config.style == "gazebo" else None
        )
        # a Gazebo-style reset goes back to the world's initial state: keep its seed
        self._initial_seed = (
            config.seed if config.seed is not None else random.SystemRandom().randrange(2**31)
        )
        if config.style == "gazebo":
            self._arena.reset(np.random.default_rng(self._initial_seed))

        self._context = rclpy.Context()
        rclpy.init(
            context=self._context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        try:
            self.node = rclpy.create_node(config.node_name, context=self._context)
            self.node.declare_parameter("seed", -1 if config.seed is None else config.seed)
            self._create_interfaces()
            self._executor = events_executor(self._context)
            self._executor.add_node(self.node)
        except BaseException:
            self._context.try_shutdown()
            raise
        self._delayed = (
            _Delayed(config.latency, config.jitter, config.seed)
            if config.latency > 0 or config.jitter > 0
            else None
        )
        self._threads = [threading.Thread(target=self._spin, name="marlspec-sim-spin", daemon=True)]
        if config.rate > 0:
            self._threads.append(
                threading.Thread(target=self._tick, name="marlspec-sim-tick", daemon=True)
            )
        self._scan_delayed = (
            _Delayed(config.scan_latency, 0.0, config.seed) if config.scan_latency > 0 else None
        )
        if config.scan_rate > 0:
            self._threads.append(
                threading.Thread(target=self._scan, name="marlspec-sim-scan", daemon=True)
            )
        self._closed = False

    def _create_interfaces(self) -> None:
        """Publishers, subscriptions and services of the configured layout (``style``)."""
        config = self.config
        gazebo = config.style == "gazebo"
        command_type = load_interface(
            "geometry_msgs/msg/Twist" if gazebo else "geometry_msgs/msg/TwistStamped"
        )
        reset_type = load_interface("std_srvs/srv/Empty" if gazebo else "std_srvs/srv/Trigger")
        # the ros_gz bridge offers the ROS default QoS (reliable, volatile, depth 10)
        odom_qos = qos_profile("reliable", "volatile" if gazebo else "transient_local", 5)
        cmd_qos = qos_profile("reliable", "volatile", 10)
        odom, cmd = (
            ("/model/{}/odometry", "/model/{}/cmd_vel") if gazebo else ("/{}/odom", "/{}/cmd_vel")
        )
        self._publishers = [
            self.node.create_publisher(self._odometry, odom.format(name), odom_qos)
            for name in self._names
        ]
        self._subscriptions = [
            self.node.create_subscription(
                command_type, cmd.format(name), self._on_command(i), cmd_qos
            )
            for i, name in enumerate(self._names)
        ]
        self._clock = (
            self.node.create_publisher(
                self._clock_type, "/clock", qos_profile("reliable", "volatile", 10)
            )
            if self._clock_type is not None
            else None
        )
        if gazebo:
            self.node.create_service(reset_type, "/reset_simulation", self._on_reset_simulation)
        else:
            self.node.create_service(reset_type, f"/{config.node_name}/reset", self._on_reset)
        self._scan_type = (
            load_interface("sensor_msgs/msg/LaserScan") if config.scan_rate > 0 else None
        )
        scan = "/model/{}/scan" if gazebo else "/{}/scan"
        self._scan_publishers = (
            [
                self.node.create_publisher(self._scan_type, scan.format(name), cmd_qos)
                for name in self._names
            ]
            if self._scan_type is not None
            else []
        )
        set_bool = load_interface("std_srvs/srv/SetBool")
        self.node.create_service(set_bool, f"/{config.node_name}/pause", self._on_pause)

    # -- callbacks (executor thread) -----------------------------------------------------

    def _on_command(self, index: int) -> Any:
        codec = self.codec

        lockstep = self.config.rate <= 0

        stamped = self.config.style != "gazebo"

        def on_command(message: Any) -> None:
            if stamped:
                stamp = message.header.stamp
                target = codec.commit(stamp.sec, stamp.nanosec)
                twist = message.twist
            else:  # a plain Twist: for the next commit, whatever that is when it arrives
                target, twist = -1, message
            with self._cond:
                if target < 0:
                    target = self.commit + 1
                if 0 < target <= self._floor:
                    return  # computed before the last reset
                self._pending[index].append((target, twist.linear.x, twist.angular.z))
                if not (lockstep and self._ready() and not self._halted()):
                    return
                committed = self._advance()  # lockstep: commit right here, no thread hop
            self._emit(*committed)

        return on_command

    def _on_reset(self, request: Any, response: Any) -> Any:
        seed = int(self.node.get_parameter("seed").value)
        with self._cond:
            self._arena.reset(np.random.default_rng(None if seed < 0 else seed))
            self._pending = [[] for _ in self._names]
            self._applied = [(0.0, 0.0)] * self.config.robots
            self.commit += 1
            self._floor = self.commit
            commit = self.commit
            if self.config.rate > 0:  # the next commit comes a full period after the reset
                self._next_tick = time.monotonic() + 1.0 / self.config.rate
            poses = [self._arena.pose(i) for i in range(self.config.robots)]
            self._cond.notify_all()
        self._publish(commit, poses)
        response.success = True
        response.message = f"commit={commit} seed={seed}"
        return response

    def _on_reset_simulation(self, request: Any, response: Any) -> Any:
        """Gazebo-style: back to the initial state, sim time restarts at 0 (``Empty``)."""
        seed = int(self.node.get_parameter("seed").value)
        with self._cond:
            self._arena.reset(np.random.default_rng(self._initial_seed if seed < 0 else seed))
            self._pending = [[] for _ in self._names]
            self._applied = [(0.0, 0.0)] * self.config.robots
            self.commit = self._floor = 0
            if self.config.rate > 0:
                self._next_tick = time.monotonic() + 1.0 / self.config.rate
            poses = [self._arena.pose(i) for i in range(self.config.robots)]
            self._cond.notify_all()
        self._publish(0, poses)
        return response

    def _on_pause(self, request: Any, response: Any) -> Any:
        with self._cond:
            self.paused = bool(request.data)
            self._cond.notify_all()
        response.success = True
        response.message = "paused" if request.data else "running"
        return response

    # -- threads -------------------------------------------------------------------------

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=_SPIN_TIMEOUT)
            except ExternalShutdownException:
                return
            except Exception as err:  # a broken context: stop the sim rather than spin on it
                say(f"marlspec sim: executor failed: {err!r}")
                self._stop.set()
                return

    def _halted(self) -> bool:
        stall = self.config.faults.stall_at
        return self.paused or (stall is not None and self.commit >= stall)

    def _ready(self) -> bool:
        """Lockstep: every robot has a command for a commit after the current one."""
        nxt = self.commit + 1
        return all(any(t >= nxt for t, _, _ in pending) for pending in self._pending)

    def _tick(self) -> None:
        """Timer mode: commit at every steady-clock tick (lockstep commits in ``_on_command``)."""
        period = 1.0 / self.config.rate
        with self._cond:
            self._next_tick = time.monotonic() + period
        while not self._stop.is_set():
            with self._cond:
                # a reset moves _next_tick to one period after itself: waiting re-reads it
                while not self._stop.is_set() and time.monotonic() < self._next_tick:
                    self._cond.wait(max(0.0, self._next_tick - time.monotonic()))
                if self._stop.is_set():
                    return
                now = time.monotonic()
                self._next_tick += period
                if self._next_tick < now:  # fell behind (suspended, overloaded): do not race
                    self._next_tick = now + period
                if self._halted():
                    continue
                committed = self._advance()
            self._emit(*committed)

    def _scan(self) -> None:
        """Publish every robot's laser scan at ``scan_rate`` (steady clock), stamped with the
        commit current when the scan is taken."""
        period = 1.0 / self.config.scan_rate
        due = time.monotonic()
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            due = max(due + period, time.monotonic())
            with self._cond:
                commit = self.commit
                poses = [self._arena.pose(i) for i in range(self.config.robots)]
            self._publish_scans(commit, poses)

    def _publish_scans(self, commit: int, poses: Sequence[Pose]) -> None:
        if self._scan_type is None:  # pragma: no cover - the thread runs only with scans
            return
        stamp = self.codec.stamp(commit)
        for i, pose in enumerate(poses):
            message = fill_scan(
                self._scan_type(), stamp, self._frames[i], pose, self.config.arena_size / 2
            )
            if self._scan_delayed is not None:
                self._scan_delayed.put(i, self._scan_publishers[i], message)
            else:
                self._scan_publishers[i].publish(message)

    def _advance(self) -> tuple[int, list[Pose]]:
        """One commit: apply due commands, integrate, count (call with the lock held)."""
        self.commit += 1
        commit = self.commit
        die_at = self.config.faults.die_at
        if die_at is not None and commit >= die_at:
            say(f"marlspec sim: fault: dying at commit {commit}")
            os._exit(3)
        self._arena.step(self._take_commands(commit), self._dt)
        return commit, [self._arena.pose(i) for i in range(self.config.robots)]

    def _emit(self, commit: int, poses: list[Pose]) -> None:
        self._publish(commit, poses)
        if self.config.faults.backwards_at == commit:
            self._publish(commit - 3, poses[:1])

    def _take_commands(self, commit: int) -> list[tuple[float, float]]:
        """Each robot's newest command whose target has come (older ones are dropped)."""
        for i, pending in enumerate(self._pending):
            due = [c for c in pending if c[0] <= commit]
            if due:
                _, v, w = due[-1]
                self._applied[i] = (v, w)
                self._pending[i] = [c for c in pending if c[0] > commit]
        return list(self._applied)

    def _publish(self, commit: int, poses: Sequence[Pose]) -> None:
        with self._publish_lock:  # the reset callback and the tick thread share the messages
            if self._clock is not None and self._clock_type is not None:
                clock = self._clock_type()
                clock.clock.sec, clock.clock.nanosec = self.codec.stamp(commit)
                self._clock.publish(clock)
            self._publish_locked(commit, poses)

    def _publish_locked(self, commit: int, poses: Sequence[Pose]) -> None:
        sec, nanosec = self.codec.stamp(commit)
        for i, pose in enumerate(poses):
            if i in self._silent:
                continue
            # a message published at once is serialised by publish(): it can be reused
            message = self._odometry() if self._delayed is not None else self._messages[i]
            message.header.stamp.sec = sec
            message.header.stamp.nanosec = nanosec
            message.header.frame_id = "odom"
            message.child_frame_id = self._frames[i]
            position = message.pose.pose.position
            position.x, position.y = pose.x, pose.y
            orientation = message.pose.pose.orientation
            orientation.z, orientation.w = math.sin(pose.yaw / 2), math.cos(pose.yaw / 2)
            message.twist.twist.linear.x = pose.v
            message.twist.twist.angular.z = pose.w
            if self._delayed is not None:
                self._delayed.put(i, self._publishers[i], message)
            else:
                self._publishers[i].publish(message)

    # -- lifecycle -----------------------------------------------------------------------

    def start(self) -> None:
        """Publish the initial state (commit 0), then start spinning and committing."""
        with self._cond:
            poses = [self._arena.pose(i) for i in range(self.config.robots)]
        self._publish(self.commit, poses)
        for thread in self._threads:
            thread.start()

    @property
    def stopped(self) -> bool:
        """Whether the sim stopped (closed, or its executor failed)."""
        return self._stop.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the sim stops or ``timeout`` passes; ``True`` when it stopped."""
        return self._stop.wait(timeout)

    def close(self) -> None:
        """Stop the threads, destroy the node, shut the context down (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for thread in self._threads:
            if thread.is_alive():
                thread.join(timeout=2.0)
        for delayed in (self._delayed, self._scan_delayed):
            if delayed is not None:
                delayed.close()
        try:
            self._executor.shutdown(timeout_sec=1.0)
        except TypeError:  # pragma: no cover - EventsExecutor.shutdown() takes no timeout
            self._executor.shutdown()
        self.node.destroy_node()
        self._context.try_shutdown()


_POLL = 0.05
"""How often :func:`serve` looks for a signal or a stopped executor (s)."""


def serve(config: SimConfig, *, announce: bool = False, watch_stdin: bool = False) -> int:
    """Run the sim in the foreground until SIGINT or SIGTERM (or stdin closing).

    Returns:
        The exit status: 0 after a clean stop, 1 when the executor failed.
    """
    stopping = StopRequest()  # its handler takes no lock (see StopRequest: a self-deadlock)
    previous = {s: signal.signal(s, stopping.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    sim = SimNode(config)
    try:
        sim.start()
        if watch_stdin:  # on the descriptor: see process.watch_stdin (an abort at exit)
            watch_stdin_closing(stopping.closed, "marlspec-sim-stdin")
        domain = os.environ.get("ROS_DOMAIN_ID", "0")
        if announce:
            sys.stdout.write(f"marlspec-sim ready pid={os.getpid()} domain={domain}\n")
            sys.stdout.flush()
        else:
            say(
                f"marlspec sim: {config.robots} robots, "
                + (f"{config.rate:g} Hz" if config.rate > 0 else "lockstep")
                + f", dt {config.period:g} s, node /{config.node_name}, domain {domain} "
                "(Ctrl-C stops)"
            )
        while not stopping.wait(_POLL):
            if sim.stopped:
                return 1
        return 0
    finally:
        sim.close()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m marlspec.ros.sim [options]`` (the same options as ``marlspec sim``)."""
    import argparse

    from .cli import add_sim_arguments, sim_config_from_args
    from .errors import RosUnavailable

    parser = argparse.ArgumentParser(prog="python -m marlspec.ros.sim")
    add_sim_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = sim_config_from_args(args)
    except ValueError as err:
        parser.error(str(err))
    try:
        return serve(config, announce=args.announce, watch_stdin=args.watch_stdin)
    except RosUnavailable as err:
        say(f"marlspec sim: {err}")
        return 2


if __name__ == "__main__":
    sys.exit(main())
