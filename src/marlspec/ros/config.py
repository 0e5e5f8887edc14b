"""Typed configuration of the connector (frozen dataclasses); the built-in sim's is in
:mod:`.simconfig`.

The defaults describe the built-in sim, so ``ConnectorConfig()`` attaches to ``marlspec sim``
with its defaults. Every topic name, message type, field and service is a field, so the same
connector attaches to an external graph (a Gazebo world behind a ros_gz bridge) through a TOML
file read by :func:`load_config` (``docs/ros2.md`` has an example).
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar

from .joined import JoinConfig, JoinedTopic
from .kinematics import MAX_ANGULAR, MAX_LINEAR, ROBOT_RADIUS

__all__ = [
    "DEFAULT_ACTIONS",
    "CommandFields",
    "ConnectorConfig",
    "JoinConfig",
    "JoinedTopic",
    "ObservationFields",
    "QosConfig",
    "RequestFields",
    "ServiceCall",
    "TaskConfig",
    "load_config",
]

RequestFields = tuple[tuple[str, bool | int | float | str], ...]
"""Fields of a service request as ``(attribute path, value)`` pairs, such as
``(("reset.all", True),)``; a TOML table (``[reset_request]`` with ``reset.all = true``) or a
mapping is accepted and flattened to this form."""

_COMMIT_SOURCES = ("stamp", "clock", "field", "arrival")
_RESET_PROTOCOLS = ("reply", "stamps_back", "fresh")

DEFAULT_ACTIONS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (MAX_LINEAR, 0.0),
    (MAX_LINEAR / 2, MAX_ANGULAR / 2),
    (MAX_LINEAR / 2, -MAX_ANGULAR / 2),
    (-MAX_LINEAR / 2, 0.0),
)
"""Discrete action ``i`` commands ``(linear m/s, angular rad/s)``: stop, forward, arc left, arc
right, back up."""

_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_TOPIC = re.compile(r"(/|~/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
"""A ROS 2 topic name: absolute, private (``~/``) or relative, tokens between ``/``."""
"""A ROS 2 node name, or a topic name token (no leading digit, no ``/``, ``~`` or space)."""
_MAX_COMMIT_RATE = 10_000.0
"""Commits per second the sim can be asked for (far past what it keeps up with)."""
SCAN_BEAMS = 4
"""Beams of the built-in sim's laser scan: ahead, left, behind, right."""
_MIN_PERIOD = 1e-4
"""Sim seconds per commit, at least (commits are read back from nanosecond stamps)."""


@dataclass(frozen=True, slots=True)
class QosConfig:
    """QoS of one topic family (see ``docs/ros2.md`` for what to pick against Gazebo)."""

    reliability: Literal["reliable", "best_effort"] = "reliable"
    durability: Literal["volatile", "transient_local"] = "volatile"
    """``transient_local`` on a reader only matches transient-local writers (the built-in sim's)."""
    depth: int = 10


@dataclass(frozen=True, slots=True)
class ObservationFields:
    """Attribute paths of the quantities the connector reads in an observation message."""

    stamp: str = "header.stamp"
    """A ``builtin_interfaces/Time``: the commit tag (``commit = floor(stamp / commit_period)``)."""
    x: str = "pose.pose.position.x"
    y: str = "pose.pose.position.y"
    orientation: str = "pose.pose.orientation"
    """A quaternion with ``x, y, z, w``; the connector uses its yaw."""
    linear: str = "twist.twist.linear.x"
    angular: str = "twist.twist.angular.z"


@dataclass(frozen=True, slots=True)
class CommandFields:
    """Attribute paths the connector writes in a command message."""

    stamp: str = "header.stamp"
    """Where the target commit goes (as ``target * commit_period``); empty for ``Twist``."""
    linear: str = "twist.linear.x"
    angular: str = "twist.angular.z"


def _flatten(value: Any, where: str) -> RequestFields:
    """``{"reset": {"all": True}}`` or ``{"reset.all": True}`` as ``(("reset.all", True),)``."""
    if isinstance(value, Mapping):
        pairs: list[tuple[str, bool | int | float | str]] = []
        for key, item in value.items():
            if not isinstance(key, str) or not key:
                raise ValueError(f"{where}: field names must be non-empty strings, got {key!r}")
            if isinstance(item, Mapping):
                pairs += [(f"{key}.{k}", v) for k, v in _flatten(item, f"{where}.{key}")]
            else:
                pairs += _flatten(((key, item),), where)
        return tuple(pairs)
    if not isinstance(value, tuple | list):
        raise ValueError(f"{where} must be a table of request fields, got {value!r}")
    out: list[tuple[str, bool | int | float | str]] = []
    for pair in value:
        if not (isinstance(pair, tuple | list) and len(pair) == 2 and isinstance(pair[0], str)):
            raise ValueError(f"{where} must hold (field, value) pairs, got {pair!r}")
        path, item = pair
        if not isinstance(item, bool | int | float | str):
            raise ValueError(
                f"{where}.{path} must be a boolean, integer, float or string, got {item!r}"
            )
        out.append((path, item))
    return tuple(out)


@dataclass(frozen=True, slots=True)
class ServiceCall:
    """A service the connector calls, with the request fields it sets (``""``: none)."""

    service: str = ""
    type: str = ""
    """A service type such as ``std_srvs/srv/SetBool`` (any installed ``pkg/srv/Type``)."""
    request: RequestFields = ()
    """Request fields by attribute path, such as ``(("data", True),)``."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "request", _flatten(self.request, "request"))
        if bool(self.service) != bool(self.type):
            raise ValueError(
                f"a service call needs both a service and a type, got {self.service!r} and "
                f"{self.type!r}"
            )


@dataclass(frozen=True, slots=True)
class TaskConfig:
    """The goal-reaching task the connector computes from observations.

    Each robot gets a seeded goal; reaching it (within ``goal_radius``) terminates that agent
    with ``goal_reward``; touching another robot or a wall costs ``collision_penalty`` per step;
    each step costs ``step_cost`` and pays ``progress_reward`` per metre of progress to the goal.
    After ``max_steps`` steps every remaining agent is truncated.
    """

    arena_size: float = 3.0
    """Side of the square arena centred on the origin, m (observations are scaled by it)."""
    robot_radius: float = ROBOT_RADIUS
    goal_radius: float = 0.15
    min_goal_distance: float = 0.5
    max_steps: int = 200
    progress_reward: float = 1.0
    step_cost: float = 0.01
    collision_penalty: float = 0.1
    goal_reward: float = 1.0
    actions: tuple[tuple[float, float], ...] = DEFAULT_ACTIONS
    """The discrete action table: action ``i`` commands ``actions[i] = (linear, angular)``."""


@dataclass(frozen=True, slots=True)
class ConnectorConfig:
    """Everything :class:`~marlspec.ros.Ros2ParallelEnv` needs to know about a graph.

    Topic names may contain ``{robot}``, replaced by each robot's name (the agent id).
    """

    robots: tuple[str, ...] = ("robot_0", "robot_1", "robot_2")
    observation_topic: str = "/{robot}/odom"
    observation_type: str = "nav_msgs/msg/Odometry"
    observation_fields: ObservationFields = field(default_factory=ObservationFields)
    observation_qos: QosConfig = field(
        default_factory=lambda: QosConfig(durability="transient_local")
    )
    command_topic: str = "/{robot}/cmd_vel"
    command_type: str = "geometry_msgs/msg/TwistStamped"
    """``geometry_msgs/msg/TwistStamped`` (carries the target commit) or ``.../Twist``."""
    command_fields: CommandFields = field(default_factory=CommandFields)
    command_qos: QosConfig = field(default_factory=lambda: QosConfig(durability="transient_local"))
    commit_period: float = 0.05
    """Sim seconds per commit: the built-in sim's ``dt``, or your control period on sim time."""
    reset_service: str = "/marlspec_sim/reset"
    reset_type: str = "std_srvs/srv/Trigger"
    """``std_srvs/srv/Trigger`` (its message may say ``commit=K``), ``std_srvs/srv/Empty``, or
    ``""`` for no reset service (reset then waits for a fresh observation of every robot)."""
    seed_parameter: str = "/marlspec_sim:seed"
    """``node:parameter`` set to the reset seed before each reset (``""``: seeds not sent)."""
    reset_request: RequestFields = ()
    """Fields set in the reset request (``reset.all = true`` for a world-control service)."""
    reset_protocol: Literal["reply", "stamps_back", "fresh"] = "reply"
    """How a reset is known to have taken effect (``docs/ros2.md``, "Reset protocols"):
    ``reply``: the answer says ``commit=K`` (a ``Trigger``), older commits are dropped (without
    it, ``fresh``); ``stamps_back``: the sim restarts its clock, and each robot's first message
    stamped at or below its newest commit before the reset is the first after it; ``fresh``:
    each robot's first message ``reset_settle`` commits past the newest seen at the answer."""
    reset_settle: int = 1
    """``fresh`` resets: how many commits past the newest one seen at the answer to wait."""
    pause: ServiceCall = field(default_factory=ServiceCall)
    """Called by ``env.pause()`` (``[pause]`` with ``service``, ``type``, ``request``)."""
    unpause: ServiceCall = field(default_factory=ServiceCall)
    """Called by ``env.unpause()``."""
    commit_source: Literal["stamp", "clock", "field", "arrival"] = "stamp"
    """Where a message's commit comes from (``docs/ros2.md``, "Commit sources"): ``stamp``:
    ``floor(observation_fields.stamp / commit_period)``; ``clock``: the newest ``clock_topic``
    time received before the message, over ``commit_period``; ``field``: the integer at
    ``commit_field``; ``arrival``: the count of the robot's messages received since the reset."""
    commit_field: str = ""
    """``commit_source = "field"``: the attribute path of an integer commit counter."""
    clock_topic: str = "/clock"
    """``commit_source = "clock"``: a ``rosgraph_msgs/msg/Clock`` topic."""
    await_observations: bool = True
    """Construction waits (``connect_timeout``) for a first message of every robot; turn off
    only for a graph that publishes nothing until it is commanded (then no ``stamps_back``)."""
    domain_id: int | None = None
    """ROS domain of the connector's own context (``None``: the ``ROS_DOMAIN_ID`` variable)."""
    step_timeout: float = 2.0
    """Bound of one step's wait for its commit milestone, s (past it: ``CommitTimeout``)."""
    reset_timeout: float = 5.0
    connect_timeout: float = 6.0
    """Bound of the start-up wait for the graph (topics, types, subscribers, services, a first
    message of every robot), s; below ``marlspec check``'s ``--timeout`` (10 s), which bounds
    building the env as a whole, so a graph that does not match is reported as itself."""
    resend_interval: float = 0.25
    """A step that sees no progress for this long publishes its commands again (same target)."""
    executor: Literal["events", "single"] = "events"
    """``events``: rclpy's C++ EventsExecutor; ``single``: SingleThreadedExecutor (slower)."""
    node_name: str = "marlspec_connector"
    task: TaskConfig = field(default_factory=TaskConfig)
    task_target: str = ""
    """A user task (``docs/ros2.md``, "Your own task"): ``package.module:attr`` or
    ``path/to/file.py:attr``, called with the agent names (``task = "..."`` in TOML)."""
    joined_topics: tuple[JoinedTopic, ...] = ()
    """Further topics of every robot joined to ``observation_topic`` by stamp (``docs/ros2.md``,
    "Several topics per robot"; ``[[joined_topics]]`` in TOML)."""
    join: JoinConfig = field(default_factory=JoinConfig)
    """The approximate-time join's slop and queue size."""

    def __post_init__(self) -> None:
        if not self.robots or len(set(self.robots)) != len(self.robots):
            raise ValueError(f"robots must be distinct names, got {self.robots!r}")
        for name in ("step_timeout", "reset_timeout", "connect_timeout", "commit_period"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        if not _NAME_TOKEN.fullmatch(self.node_name):
            raise ValueError(
                "node_name must be a valid ROS node name (a letter or '_', then letters, digits "
                f"or '_'), got {self.node_name!r}"
            )
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id must be in 0..232, got {self.domain_id}")
        self._check_topics()
        self._check_protocols()

    def _check_topics(self) -> None:
        """Robot names that can stand in a topic name, and per-robot topics that are valid
        names and differ from robot to robot (a template without ``{robot}`` gave every agent
        robot_0's odometry, and a certificate: the graph offers the topic, ROS-4 is satisfied)."""
        for robot in self.robots:
            if not _NAME_TOKEN.fullmatch(robot):
                raise ValueError(
                    "robots must be names that can stand in a topic name (a letter or '_', "
                    f"then letters, digits or '_'), got {robot!r}"
                )
        templates = [("observation_topic", self.observation_topic)]
        templates.append(("command_topic", self.command_topic))
        templates += [
            (f"joined_topics[{i}].topic", j.topic) for i, j in enumerate(self.joined_topics)
        ]
        for name, template in templates:
            topics = [self.topic(template, robot) for robot in self.robots]
            bad = next((t for t in topics if not _TOPIC.fullmatch(t)), None)
            if bad is not None:
                raise ValueError(
                    f"{name} {template!r} gives {bad!r}, not a ROS topic name (tokens of "
                    "letters, digits and '_' between '/', no other {substitution} than {robot})"
                )
            if len(set(topics)) != len(topics):
                raise ValueError(
                    f"{name} {template!r} names one topic for every robot: write {{robot}} "
                    "where each robot's name goes (as in '/model/{robot}/odometry')"
                )

    def _check_protocols(self) -> None:
        object.__setattr__(self, "reset_request", _flatten(self.reset_request, "reset_request"))
        if self.commit_source not in _COMMIT_SOURCES:
            raise ValueError(f"commit_source must be one of {_COMMIT_SOURCES}")
        if self.reset_protocol not in _RESET_PROTOCOLS:
            raise ValueError(f"reset_protocol must be one of {_RESET_PROTOCOLS}")
        if self.commit_source == "field" and not self.commit_field:
            raise ValueError('commit_source = "field" needs commit_field (an attribute path)')
        if self.reset_settle < 0:
            raise ValueError(f"reset_settle must be >= 0, got {self.reset_settle}")
        if self.reset_protocol == "stamps_back" and not self.await_observations:
            raise ValueError(
                'reset_protocol = "stamps_back" needs await_observations: the newest commit '
                "of each robot before the reset is what a restarted clock goes back from"
            )
        if self.reset_protocol == "stamps_back" and not self.reset_type:
            raise ValueError('reset_protocol = "stamps_back" needs a reset service (reset_type)')
        if self.reset_protocol == "stamps_back" and self.commit_source == "arrival":
            raise ValueError('reset_protocol = "stamps_back" cannot read arrival counts')
        if self.joined_topics and self.commit_source not in ("stamp", "clock"):
            raise ValueError(
                'joined_topics need commit_source = "stamp" or "clock": the commit of every '
                "topic's message is what a joined set's commit is made of"
            )

    def topic(self, template: str, robot: str) -> str:
        """A topic name for ``robot``."""
        return template.replace("{robot}", robot)

    def replace(self, **changes: Any) -> ConnectorConfig:
        """A copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes)


# -- TOML ------------------------------------------------------------------------------------

C = TypeVar("C")


def _convert(kind: Any, value: Any, where: str) -> Any:
    if kind == RequestFields:
        return _flatten(value, where)
    origin = typing.get_origin(kind)
    if dataclasses.is_dataclass(kind) and isinstance(kind, type):
        if not isinstance(value, Mapping):
            raise ValueError(f"{where} must be a table, got {type(value).__name__}")
        return _build(kind, value, where)
    if origin is Literal:
        if value not in typing.get_args(kind):
            raise ValueError(f"{where} must be one of {typing.get_args(kind)!r}, got {value!r}")
        return value
    if origin in (types.UnionType, typing.Union):
        options = [a for a in typing.get_args(kind) if a is not type(None)]
        return None if value is None else _convert(options[0], value, where)
    if origin is tuple:
        args = typing.get_args(kind)
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where} must be an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{where} must have {len(args)} items, got {len(value)}")
        return tuple(
            _convert(a, v, f"{where}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if kind in (int, str, bool):
        if type(value) is not kind:
            raise ValueError(f"{where} must be a {kind.__name__}, got {value!r}")
        return value
    raise TypeError(f"cannot read {where} of type {kind!r} from TOML")  # pragma: no cover


def _build(cls: type[C], raw: Mapping[str, Any], where: str) -> C:
    hints = typing.get_type_hints(cls, localns=globals())  # JoinedTopic names QosConfig
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(raw) - names)
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(unknown)} in {where or 'the top level'}; "
            f"known: {', '.join(sorted(names))}"
        )
    values = {
        key: _convert(hints[key], value, f"{where}.{key}" if where else key)
        for key, value in raw.items()
    }
    return cls(**values)


def load_config(path: str | Path) -> ConnectorConfig:
    """Read a :class:`ConnectorConfig` from a TOML file (keys are the field names).

    Raises:
        ValueError: for an unknown key or a value of the wrong type, naming it.
        OSError, tomllib.TOMLDecodeError: when the file cannot be read or parsed.
    """
    with Path(path).open("rb") as handle:
        raw = tomllib.load(handle)
    if isinstance(raw.get("task"), str):  # task = "mypkg.tasks:MyTask"
        raw["task_target"] = raw.pop("task")
    return _build(ConnectorConfig, raw, "")
