"""Helpers for testing against real ROS 2 graphs: isolated domains, sims, leak checks.

Every helper bounds its waits; none sleeps to synchronise. Used by marlspec's own tests and
usable by yours::

    with isolated_domain() as domain, running_sim(SimConfig(rate=0), domain) as sim:
        env = Ros2ParallelEnv(SimConfig(rate=0).connector(domain_id=domain), sim=None)
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Collection, Iterator
from typing import Any

from .commit import CommitCodec
from .process import SimProcess, lease_domain
from .simconfig import SimConfig

__all__ = [
    "OdometryRecorder",
    "isolated_domain",
    "leaked_threads",
    "pid_alive",
    "running_sim",
    "wait_until",
]


@contextlib.contextmanager
def isolated_domain() -> Iterator[int]:
    """Lease a free ROS domain id and point this process's ROS environment at it.

    Sets ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` for the block (child
    processes inherit them) and restores both after.
    """
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    with lease_domain() as lease:
        os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        try:
            yield lease.domain_id
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@contextlib.contextmanager
def running_sim(config: SimConfig, domain_id: int) -> Iterator[SimProcess]:
    """A started sim process, stopped (its whole group) when the block ends."""
    sim = SimProcess(config, domain_id=domain_id)
    try:
        yield sim.start()
    finally:
        sim.close()


def wait_until(predicate: Callable[[], bool], timeout: float, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` passes; whether it held."""
    deadline = time.monotonic() + timeout
    gate = threading.Event()
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        gate.wait(interval)


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists (and is not a zombie)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as handle:
            state = handle.read().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


def leaked_threads(
    prefix: str = "marlspec-", besides: Collection[threading.Thread] = ()
) -> list[threading.Thread]:
    """Live threads whose name starts with ``prefix``, but those in ``besides`` (a snapshot of
    ``threading.enumerate()`` taken before the code under test ran: threads other code in the
    same process left, such as a trainer's abandoned worker, are not this code's leak)."""
    return [
        t
        for t in threading.enumerate()
        if t.name.startswith(prefix) and t.is_alive() and t not in besides
    ]


class OdometryRecorder:
    """A node of its own that records every observation message: ``(robot, commit) -> (x, y)``.

    Args:
        robots: the robot names (topics ``/<robot>/odom``).
        period: sim seconds per commit.
        domain_id: the ROS domain (``None``: ``ROS_DOMAIN_ID``).
    """

    def __init__(self, robots: tuple[str, ...], period: float, domain_id: int | None) -> None:
        from ._deps import events_executor, load_interface, qos_profile, rclpy_module

        rclpy = rclpy_module()
        from rclpy.signals import SignalHandlerOptions

        self.codec = CommitCodec.from_seconds(period)
        self.poses: dict[tuple[str, int], tuple[float, float]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._context = rclpy.Context()
        rclpy.init(
            context=self._context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        odometry = load_interface("nav_msgs/msg/Odometry")
        self.node = rclpy.create_node("marlspec_recorder", context=self._context)
        qos = qos_profile("reliable", "volatile", 100)
        self._subscriptions = [
            self.node.create_subscription(odometry, f"/{robot}/odom", self._record(robot), qos)
            for robot in robots
        ]
        self._executor = events_executor(self._context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="marlspec-test-recorder")
        self._thread.start()

    def _record(self, robot: str) -> Callable[[Any], None]:
        def on_message(message: Any) -> None:
            stamp = message.header.stamp
            commit = self.codec.commit(stamp.sec, stamp.nanosec)
            position = message.pose.pose.position
            with self._lock:
                self.poses[(robot, commit)] = (position.x, position.y)

        return on_message

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except ExternalShutdownException:
                return

    def wait_ready(self, robots: tuple[str, ...], timeout: float) -> bool:
        """Wait until a message of every robot arrived (discovery is done)."""
        return wait_until(
            lambda: all(any(r == robot for r, _ in list(self.poses)) for robot in robots), timeout
        )

    def pose(self, robot: str, commit: int) -> tuple[float, float] | None:
        """The recorded position of ``robot`` at ``commit``."""
        with self._lock:
            return self.poses.get((robot, commit))

    def close(self) -> None:
        """Stop spinning and shut the node's context down (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._context.try_shutdown()
