"""ROS 2 connector benchmark: step latency against raw rclpy round trips, and a rate sweep.

Part 1, unlimited rate: the built-in sim in lockstep (it commits as soon as every robot has a
command), 3 robots. Interleaved in rounds, in one run:

- raw ping-pong: one ``std_msgs/Int64`` to an echo process and back (the main thread publishes
  and spins the executor until the answer is in; nothing else runs);
- raw 3-robot exchange: three ``TwistStamped`` out, three ``Odometry`` back from an echo process
  that answers once it has all three (the connector's traffic, without the connector);
- connector step: ``Ros2ParallelEnv.step`` with random actions.

Part 2, rate sweep: the sim ticking at 10, 20, 50 and 100 Hz, ``Trainer`` with ``RandomAgent``
and every validator on; achieved steps per second and the mean action_age (``ActionAgeMetrics``).

Usage: ``python benchmarks/bench_ros.py [--quick] [--steps N] [--rounds N] [--seconds S]``
(``--quick``: 150 steps, 20 and 100 Hz only); the echo process is this script with ``--echo``.
"""

from __future__ import annotations

import argparse
import os
import platform
import select
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

import marlspec
from marlspec.ros import (
    ActionAgeMetrics,
    SimConfig,
    Stability,
    embedded_env,
    lease_domain,
)
from marlspec.ros._deps import events_executor, load_interface, qos_profile, rclpy_module
from marlspec.ros.process import ros_environment

ROBOTS = 3


# -- the echo process ----------------------------------------------------------------------


def echo() -> int:
    rclpy = rclpy_module()
    from rclpy.signals import SignalHandlerOptions

    int64 = load_interface("std_msgs/msg/Int64")
    twist = load_interface("geometry_msgs/msg/TwistStamped")
    odometry = load_interface("nav_msgs/msg/Odometry")
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("bench_echo")
    qos = qos_profile("reliable", "volatile", 10)
    pong = node.create_publisher(int64, "/bench/pong", qos)
    node.create_subscription(int64, "/bench/ping", pong.publish, qos)
    odoms = [node.create_publisher(odometry, f"/bench/r{i}/odom", qos) for i in range(ROBOTS)]
    replies = [odometry() for _ in range(ROBOTS)]
    got: dict[int, object] = {}

    def on_command(i: int):
        def handle(message) -> None:
            got[i] = message.header.stamp
            if len(got) == ROBOTS:
                for j, publisher in enumerate(odoms):
                    replies[j].header.stamp = got[j]
                    publisher.publish(replies[j])
                got.clear()

        return handle

    for i in range(ROBOTS):
        node.create_subscription(twist, f"/bench/r{i}/cmd", on_command(i), qos)
    executor = events_executor(node.context)
    executor.add_node(node)
    stop = threading.Event()

    def watch() -> None:
        sys.stdin.buffer.read()
        stop.set()

    threading.Thread(target=watch, daemon=True).start()
    print("ready", flush=True)
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    return 0


# -- raw round trips -----------------------------------------------------------------------


class Raw:
    """The bench's side of the raw exchanges, spun in the calling thread."""

    def __init__(self, domain: int) -> None:
        rclpy = rclpy_module()
        from rclpy.signals import SignalHandlerOptions

        self.child = subprocess.Popen(
            [sys.executable, __file__, "--echo"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=ros_environment(domain),
            start_new_session=True,
        )
        ready, _, _ = select.select([self.child.stdout], [], [], 30.0)
        if not ready or self.child.stdout.readline().strip() != b"ready":
            raise RuntimeError("the echo process did not start")
        int64 = load_interface("std_msgs/msg/Int64")
        twist = load_interface("geometry_msgs/msg/TwistStamped")
        odometry = load_interface("nav_msgs/msg/Odometry")
        self.context = rclpy.Context()
        rclpy.init(
            context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO
        )
        self.node = rclpy.create_node("bench_raw", context=self.context)
        qos = qos_profile("reliable", "volatile", 10)
        self.ping = self.node.create_publisher(int64, "/bench/ping", qos)
        self.pongs = 0
        self.node.create_subscription(int64, "/bench/pong", self._pong, qos)
        self.cmds = [
            self.node.create_publisher(twist, f"/bench/r{i}/cmd", qos) for i in range(ROBOTS)
        ]
        self.odoms = 0
        for i in range(ROBOTS):
            self.node.create_subscription(odometry, f"/bench/r{i}/odom", self._odom, qos)
        self.message = int64()
        self.twists = [twist() for _ in range(ROBOTS)]
        self.executor = events_executor(self.context)
        self.executor.add_node(self.node)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and (
            self.ping.get_subscription_count() == 0
            or any(c.get_subscription_count() == 0 for c in self.cmds)
            or self.node.count_publishers("/bench/pong") == 0
            or any(self.node.count_publishers(f"/bench/r{i}/odom") == 0 for i in range(ROBOTS))
        ):
            self.executor.spin_once(timeout_sec=0.02)
        for _ in range(50):  # settle discovery both ways
            self.ping_pong()
            self.exchange(0)

    def _pong(self, message) -> None:
        self.pongs += 1

    def _odom(self, message) -> None:
        self.odoms += 1

    def ping_pong(self) -> float:
        start = time.perf_counter()
        want = self.pongs + 1
        self.ping.publish(self.message)
        while self.pongs < want:
            self.executor.spin_once(timeout_sec=1.0)
        return time.perf_counter() - start

    def exchange(self, k: int) -> float:
        start = time.perf_counter()
        want = self.odoms + ROBOTS
        for publisher, message in zip(self.cmds, self.twists, strict=True):
            message.header.stamp.sec = k
            publisher.publish(message)
        while self.odoms < want:
            self.executor.spin_once(timeout_sec=1.0)
        return time.perf_counter() - start

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
        self.child.stdin.close()
        try:
            self.child.wait(5.0)
        except subprocess.TimeoutExpired:
            os.killpg(self.child.pid, 9)
            self.child.wait(5.0)


def percentiles(samples: list[float]) -> tuple[float, float]:
    ordered = sorted(samples)
    return (
        1e3 * statistics.median(ordered),
        1e3 * ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
    )


def unlimited(steps: int, rounds: int) -> None:
    per_round = max(1, steps // rounds)
    lease = lease_domain()
    raw = Raw(lease.domain_id)
    env = embedded_env(SimConfig(robots=ROBOTS, rate=0), max_steps=10**9)
    rng = np.random.default_rng(0)
    pings: list[float] = []
    exchanges: list[float] = []
    step_times: list[float] = []
    try:
        env.reset(seed=0)
        for _ in range(50):  # warm up
            env.step({a: int(rng.integers(5)) for a in env.agents})
        wall = 0.0
        for r in range(rounds):
            order = [0, 1, 2][r % 3 :] + [0, 1, 2][: r % 3]
            for part in order:
                if part == 0:
                    pings += [raw.ping_pong() for _ in range(per_round)]
                elif part == 1:
                    exchanges += [raw.exchange(r * per_round + i) for i in range(per_round)]
                else:
                    actions = [
                        {a: int(rng.integers(5)) for a in env.agents} for _ in range(per_round)
                    ]
                    start = time.perf_counter()
                    for joint in actions:
                        t = time.perf_counter()
                        env.step(joint)
                        step_times.append(time.perf_counter() - t)
                    wall += time.perf_counter() - start
        stats = env.stats
    finally:
        env.close()
        raw.close()
        lease.release()
    ping50, ping99 = percentiles(pings)
    ex50, ex99 = percentiles(exchanges)
    st50, st99 = percentiles(step_times)
    print(
        f"unlimited rate (lockstep sim, {ROBOTS} robots): {len(step_times)} steps, "
        f"{len(pings)} ping-pongs, {len(exchanges)} exchanges in {rounds} interleaved rounds"
    )
    print(
        f"  raw rclpy ping-pong (std_msgs/Int64)        p50 {ping50:6.3f} ms   p99 {ping99:6.3f} ms"
    )
    print(f"  raw rclpy 3-robot exchange (3 out, 3 back)  p50 {ex50:6.3f} ms   p99 {ex99:6.3f} ms")
    print(f"  connector step (Ros2ParallelEnv.step)       p50 {st50:6.3f} ms   p99 {st99:6.3f} ms")
    ratio = st50 / ping50
    print(
        f"ratio step p50 / ping-pong p50 = {ratio:.2f}x "
        f"(goal <= 1.5x: {'met' if ratio <= 1.5 else 'MISSED'})"
    )
    print(f"ratio step p50 / 3-robot exchange p50 = {st50 / ex50:.2f}x")
    print(f"achieved step rate at unlimited rate: {len(step_times) / wall:,.0f} steps/s")
    print(f"resends: {stats.resends}, stale messages: {stats.stale}")


def sweep(rates: list[float], seconds: float) -> None:
    print(
        f"\nrate sweep ({ROBOTS} robots, Trainer + RandomAgent, validation='strict', "
        f"{seconds:g} s of steps per rate)"
    )
    print("   rate   steps   steps/s   mean action_age   max   stability counts (-1/0/1/2)")
    for rate in rates:
        steps = max(10, int(rate * seconds))
        metrics = ActionAgeMetrics()

        def factory(rate: float = rate, steps: int = steps):
            return embedded_env(SimConfig(robots=ROBOTS, rate=rate), max_steps=steps)

        with marlspec.Trainer(
            factory, marlspec.RandomAgent(seed=0), [metrics], validation="strict"
        ) as trainer:
            trainer.env.reset(seed=0)  # warm the graph up before timing
            start = time.perf_counter()
            summary = trainer.run(episodes=1, seed=0)
            wall = time.perf_counter() - start
        result = metrics.summary()
        counts = "/".join(str(result.stability.get(level, 0)) for level in Stability)
        print(
            f"  {rate:5g}  {summary.steps:6d}  {summary.steps / wall:8.1f}   "
            f"{result.mean:15.3f}   {result.max:3d}   {counts}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="a short smoke run")
    parser.add_argument("--steps", type=int, default=3000, help="steps at unlimited rate")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=5.0, help="per rate in the sweep")
    args = parser.parse_args(argv)
    if args.echo:
        return echo()
    rates = [10.0, 20.0, 50.0, 100.0]
    if args.quick:  # a smoke run (the test suite's): fewer steps, two rates
        args.steps, args.rounds, args.seconds = 150, 3, 0.3
        rates = [20.0, 100.0]
    print(
        f"ROS 2 connector benchmark: Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, rmw {os.environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')}, "
        "EventsExecutor spun in a thread of its own"
    )
    unlimited(args.steps, args.rounds)
    sweep(rates, args.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
