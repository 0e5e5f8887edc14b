"""``marlspec sim``: run the built-in multi-robot sim node in the foreground.

Registered through ``marlspec.cli.COMMAND_MODULES``. Importing this module imports neither rclpy
nor the sim: both load in the handler, so ``marlspec --help`` works without ROS 2.
"""

from __future__ import annotations

import argparse

from marlspec.outputs import say

from .simconfig import SimConfig, SimFaults

__all__ = ["add_sim_arguments", "register", "sim_config_from_args"]


def add_sim_arguments(parser: argparse.ArgumentParser) -> None:
    """The sim's options (shared by ``marlspec sim`` and ``python -m marlspec.ros.sim``)."""
    parser.add_argument("--robots", type=int, default=3, help="number of robots (default 3)")
    parser.add_argument(
        "--rate",
        type=float,
        default=20.0,
        help="commits per second; 0 = lockstep: commit when every robot has a command (default 20)",
    )
    parser.add_argument(
        "--dt", type=float, default=None, help="sim seconds per commit (default 1/rate, 0.05)"
    )
    parser.add_argument("--arena", type=float, default=3.0, help="arena side in metres")
    parser.add_argument("--latency-ms", type=float, default=0.0, help="odometry latency, ms")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="extra random latency, ms")
    parser.add_argument("--seed", type=int, default=None, help="seed of the first placement")
    parser.add_argument("--prefix", default="robot_", help="robot name prefix (robot_0, ...)")
    parser.add_argument("--node-name", default="marlspec_sim", help="node (and service) name")
    parser.add_argument(
        "--style",
        choices=("marlspec", "gazebo"),
        default="marlspec",
        help="topic layout: marlspec (commit-stamped TwistStamped, Trigger reset) or gazebo "
        "(ros_gz bridge: /model/<robot>/cmd_vel Twist, /model/<robot>/odometry on sim time, "
        "/clock, Empty /reset_simulation restarting sim time at 0)",
    )
    parser.add_argument(
        "--scan-rate",
        type=float,
        default=0.0,
        help="laser scans per second per robot on /<robot>/scan (sensor_msgs/LaserScan, "
        "stamped with the current commit; default 0: none)",
    )
    parser.add_argument("--scan-ms", type=float, default=0.0, help="laser scan latency, ms")
    faults = parser.add_argument_group("fault injection (tests, demonstrations)")
    faults.add_argument("--silent", action="append", default=[], metavar="ROBOT")
    faults.add_argument("--backwards-at", type=int, default=None, metavar="COMMIT")
    faults.add_argument("--stall-at", type=int, default=None, metavar="COMMIT")
    faults.add_argument("--die-at", type=int, default=None, metavar="COMMIT")
    parser.add_argument("--announce", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--watch-stdin", action="store_true", help=argparse.SUPPRESS)


def sim_config_from_args(args: argparse.Namespace) -> SimConfig:
    """The :class:`SimConfig` the parsed options describe.

    Raises:
        ValueError: for out-of-range values, naming them.
    """
    return SimConfig(
        robots=args.robots,
        rate=args.rate,
        dt=args.dt,
        arena_size=args.arena,
        latency=args.latency_ms / 1e3,
        jitter=args.jitter_ms / 1e3,
        seed=args.seed,
        prefix=args.prefix,
        node_name=args.node_name,
        style=args.style,
        scan_rate=args.scan_rate,
        scan_latency=args.scan_ms / 1e3,
        faults=SimFaults(
            silent=tuple(args.silent),
            backwards_at=args.backwards_at,
            stall_at=args.stall_at,
            die_at=args.die_at,
        ),
    )


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``marlspec sim`` to the ``marlspec`` command line."""
    parser = subparsers.add_parser(
        "sim",
        help="run the built-in multi-robot ROS 2 sim node (Ctrl-C stops it)",
        description="N differential-drive robots (TurtleBot3 Burger limits) in a walled arena: "
        "subscribes /<robot>/cmd_vel (geometry_msgs/TwistStamped, stamped with the target "
        "commit), publishes /<robot>/odom (nav_msgs/Odometry, stamped with its commit), "
        "serves /<node>/reset (std_srvs/Trigger; seed from the 'seed' parameter) and "
        "/<node>/pause (std_srvs/SetBool).",
    )
    add_sim_arguments(parser)
    parser.set_defaults(handler=_run)
    from .faults import register as register_faults

    register_faults(subparsers)


def _run(args: argparse.Namespace) -> int:
    try:
        config = sim_config_from_args(args)
    except ValueError as err:
        say(f"marlspec sim: {err}")
        return 2
    from .sim import serve

    return serve(config, announce=args.announce, watch_stdin=args.watch_stdin)
