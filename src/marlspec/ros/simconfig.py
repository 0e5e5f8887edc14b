"""Typed configuration of the built-in sim (frozen dataclasses): its robots, rate, arena, style
and faults, and the connector configuration that attaches to it (:meth:`SimConfig.connector`).
"""

from __future__ import annotations

import math
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from .config import (
    _MAX_COMMIT_RATE,
    _MIN_PERIOD,
    _NAME_TOKEN,
    SCAN_BEAMS,
    CommandFields,
    ConnectorConfig,
    QosConfig,
    TaskConfig,
)
from .joined import JoinedTopic
from .kinematics import ROBOT_RADIUS, placement_capacity

__all__ = ["GAZEBO_LAYOUT", "SimConfig", "SimFaults"]


@dataclass(frozen=True, slots=True)
class SimFaults:
    """Faults the built-in sim can inject (for tests and demonstrations)."""

    silent: tuple[str, ...] = ()
    """Robots whose odometry is never published (their publisher exists)."""
    backwards_at: int | None = None
    """After publishing this commit, the first robot's odometry repeats commit ``K - 3``."""
    stall_at: int | None = None
    """Stop committing after this commit; the process stays alive and answers services."""
    die_at: int | None = None
    """Exit the process (status 3) when this commit is reached."""

    def check(self, robots: tuple[str, ...]) -> None:
        """Raise ``ValueError`` unless every fault names one of ``robots`` and a commit >= 0."""
        unknown = [r for r in self.silent if r not in robots]
        if unknown:
            raise ValueError(
                f"silent robot(s) {', '.join(unknown)} not in the sim; its robots: "
                f"{', '.join(robots)}"
            )
        for name in ("backwards_at", "stall_at", "die_at"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name} must be a commit index >= 0, got {value}")


@dataclass(frozen=True, slots=True)
class SimConfig:
    """The built-in multi-robot sim (``marlspec sim``)."""

    robots: int = 3
    rate: float = 20.0
    """Commits per wall-clock second; ``0`` is lockstep: commit as soon as every robot has a
    command for the next commit (the "unlimited rate" of the benchmark)."""
    dt: float | None = None
    """Sim seconds per commit (default ``1 / rate``, or 0.05 s in lockstep)."""
    arena_size: float = 3.0
    latency: float = 0.0
    """Processing latency added before each odometry message is published, s."""
    jitter: float = 0.0
    """Uniform random extra latency per message, s (each robot's messages keep their order)."""
    seed: int | None = None
    """Seed of the first placement (later resets take their seed from the reset call)."""
    prefix: str = "robot_"
    node_name: str = "marlspec_sim"
    faults: SimFaults = field(default_factory=SimFaults)
    scan_rate: float = 0.0
    """Laser scans per wall-clock second per robot (``0``: none): ``sensor_msgs/LaserScan`` on
    ``/<robot>/scan`` (``/model/<robot>/scan`` in the gazebo style), stamped with the commit
    current when it is taken; :meth:`connector` then joins it (``joined_topics``)."""
    scan_latency: float = 0.0
    """Latency added before each scan is published, s."""
    style: Literal["marlspec", "gazebo"] = "marlspec"
    """``gazebo``: the ros_gz bridge layout (``/model/<robot>/cmd_vel`` as plain ``Twist``,
    ``/model/<robot>/odometry`` on sim time, ``/clock``, an ``Empty`` ``/reset_simulation``
    that restarts sim time at 0); ``examples/ros/gazebo_style.toml`` attaches to it."""

    def __post_init__(self) -> None:
        if isinstance(self.robots, bool) or not isinstance(self.robots, int):
            raise ValueError(f"robots must be an int, got {self.robots!r}")
        if self.robots < 1:
            raise ValueError(f"robots must be >= 1, got {self.robots}")
        for name in ("rate", "latency", "jitter", "arena_size", "scan_rate", "scan_latency"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if self.dt is not None and not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {self.dt}")
        if self.rate > _MAX_COMMIT_RATE:
            raise ValueError(
                f"rate must be at most {_MAX_COMMIT_RATE:g} commits per second, got {self.rate}"
            )
        if not self.period >= _MIN_PERIOD:
            raise ValueError(
                f"dt (sim seconds per commit) must be at least {_MIN_PERIOD:g}, got {self.period}"
            )
        if self.seed is not None and self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if not _NAME_TOKEN.fullmatch(self.prefix):
            raise ValueError(
                f"prefix must start a valid ROS name (a letter or '_', then letters, digits or "
                f"'_'), since robot names such as {self.prefix}0 are topic names; got "
                f"{self.prefix!r}"
            )
        if not _NAME_TOKEN.fullmatch(self.node_name):
            raise ValueError(
                "node_name must be a valid ROS node name (a letter or '_', then letters, digits "
                f"or '_'), got {self.node_name!r}"
            )
        capacity = placement_capacity(self.arena_size)
        if capacity < self.robots:
            raise ValueError(
                f"an arena of {self.arena_size:g} m holds at most {capacity} robot(s) (each "
                f"{2 * ROBOT_RADIUS + 0.2:g} m apart, away from the walls); "
                f"got {self.robots}"
            )
        self.faults.check(self.robot_names)

    @property
    def robot_names(self) -> tuple[str, ...]:
        """``robot_0``, ``robot_1``, ..."""
        return tuple(f"{self.prefix}{i}" for i in range(self.robots))

    def scan_topic(self) -> JoinedTopic:
        """The joined topic of the sim's laser scans (``SCAN_BEAMS`` ranges, scaled by the
        arena's diagonal)."""
        prefix = "/model/{robot}" if self.style == "gazebo" else "/{robot}"
        return JoinedTopic(
            f"{prefix}/scan",
            "sensor_msgs/msg/LaserScan",
            (f"ranges[0:{SCAN_BEAMS}]",),
            scale=self.arena_size * math.sqrt(2),
        )

    @property
    def period(self) -> float:
        """Sim seconds per commit."""
        if self.dt is not None:
            return self.dt
        return 1.0 / self.rate if self.rate > 0 else 0.05

    def argv(self) -> list[str]:
        """Command-line arguments of ``python -m marlspec.ros.sim`` for this configuration."""
        args = [
            f"--robots={self.robots}",
            f"--rate={self.rate!r}",
            f"--dt={self.period!r}",
            f"--arena={self.arena_size!r}",
            f"--latency-ms={self.latency * 1e3!r}",
            f"--jitter-ms={self.jitter * 1e3!r}",
            f"--prefix={self.prefix}",
            f"--node-name={self.node_name}",
            f"--style={self.style}",
        ]
        if self.scan_rate > 0:
            args += [f"--scan-rate={self.scan_rate!r}", f"--scan-ms={self.scan_latency * 1e3!r}"]
        if self.seed is not None:
            args.append(f"--seed={self.seed}")
        faults = self.faults
        args += [f"--silent={robot}" for robot in faults.silent]
        for flag, value in (
            ("--backwards-at", faults.backwards_at),
            ("--stall-at", faults.stall_at),
            ("--die-at", faults.die_at),
        ):
            if value is not None:
                args.append(f"{flag}={value}")
        return args

    def connector(self, **changes: Any) -> ConnectorConfig:
        """The connector configuration that attaches to this sim (plus ``changes``)."""
        values: dict[str, Any] = {
            "robots": self.robot_names,
            "commit_period": self.period,
            "reset_service": f"/{self.node_name}/reset",
            "seed_parameter": f"/{self.node_name}:seed",
            "task": TaskConfig(arena_size=self.arena_size),
        }
        if self.style == "gazebo":
            values.update(GAZEBO_LAYOUT)
        if self.scan_rate > 0:
            values["joined_topics"] = (self.scan_topic(),)
        values.update(changes)
        return ConnectorConfig(**values)


GAZEBO_LAYOUT: Mapping[str, Any] = types.MappingProxyType(
    {
        "observation_topic": "/model/{robot}/odometry",
        "observation_qos": QosConfig(),
        "command_topic": "/model/{robot}/cmd_vel",
        "command_type": "geometry_msgs/msg/Twist",
        "command_fields": CommandFields(stamp="", linear="linear.x", angular="angular.z"),
        "command_qos": QosConfig(),
        "reset_service": "/reset_simulation",
        "reset_type": "std_srvs/srv/Empty",
        "reset_protocol": "stamps_back",
        "seed_parameter": "",
    }
)
"""The connector fields of a Gazebo-style graph (what ``examples/ros/gazebo_style.toml`` sets)."""
