"""Replay mappings: which topics and fields of a bag make up each agent's transitions.

A mapping is a typed record, parsed once from a TOML file (or YAML when PyYAML is installed).
Two kinds exist: a :class:`TopicMapping` for ordinary bags (observation, action and reward fields
of ROS messages, and a step boundary rule), and a :class:`RecordedRunMapping` for bags written by
:class:`~marlspec.replay.BagRecorder`, which replay exactly what the run saw. The file format is
documented in ``docs/replay.md``; ``examples/replay/`` has real files.
"""

from __future__ import annotations

import enum
import importlib
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeAlias

from .errors import ReplayError

__all__ = [
    "AgentMapping",
    "FieldSource",
    "RecordedRunMapping",
    "ReplayMapping",
    "RewardFunction",
    "RewardSource",
    "StepBoundary",
    "StepRule",
    "TopicMapping",
    "load_mapping",
    "mapping_code",
    "parse_mapping",
]

MAPPING_VERSION = 1
DEFAULT_NAMESPACE = "/marlspec"
DEFAULT_TYPESTORE = "ros2_jazzy"

_PATH = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])*)*$")
_WHERE_PATH = re.compile(
    r"^[A-Za-z_][A-Za-z0-9_]*(\[(\d+|\*)\])*(\.[A-Za-z_][A-Za-z0-9_]*(\[(\d+|\*)\])*)*$"
)
_ENCODINGS = ("length", "slice", "vocabulary", "hash")
_TOPIC = re.compile(r"^/?[A-Za-z0-9_~{}/]+$")
_INT64_MAX = 2**63 - 1


class StepRule(enum.StrEnum):
    """What makes a step boundary in log time."""

    COMMIT = "commit"
    """Every message on a commit topic; its ``field`` (optional) holds the commit index."""
    DRIVER = "driver"
    """Every message on a driver topic (a sensor that paces the robot, such as ``/odom``)."""
    PERIOD = "period"
    """A fixed period of log time, from the first replayed message on."""
    TARGET = "target"
    """Every new target commit on an action topic whose messages are stamped with the commit
    they are meant for (the ROS 2 connector's commands); every source is then matched by the
    commit of its own stamp, not by log time (the commit milestone rule)."""


class RewardFunction(enum.StrEnum):
    """Reward functions that need no code."""

    ZERO = "zero"
    """0.0 every step."""
    OBSERVATION_DELTA_NORM = "observation_delta_norm"
    """The Euclidean norm of ``next_observation - observation`` (for an observation of
    positions: the distance covered in the step)."""


@dataclass(frozen=True, slots=True)
class FieldSource:
    """Numeric fields of one topic, sampled at each step boundary.

    Attributes:
        topic: the topic name, as in the bag.
        fields: field paths such as ``pose.pose.position.x`` or ``transforms[0].header.stamp.sec``;
            each names a number or a fixed-size array of numbers (flattened in order), or an
            encoding of one (the mapping's inline tables): ``len(P)``, ``P[a:b]``,
            ``vocab(P)``, ``hash(P,N)`` (:mod:`~marlspec.replay.fields`).
        where: ``(path, value)`` pairs a message must match to count for this source (for
            example a ``/tf`` message about one ``child_frame_id``); ``[*]`` in a path matches
            any element.
        where_lines: the line of each ``where`` condition in the mapping file (``None``:
            unknown), for errors about its value.
        source: the mapping file and the table this source is, for errors.
    """

    topic: str
    fields: tuple[str, ...]
    where: tuple[tuple[str, str | int | float | bool], ...] = ()
    where_lines: tuple[int | None, ...] = field(default=(), compare=False)
    source: str = field(default="", compare=False)


@dataclass(frozen=True, slots=True)
class RewardSource:
    """Where an agent's reward comes from: a field (summed over the step) or a function.

    Attributes:
        topic: the topic of the reward field.
        field: the reward field path; the reward of a step is the sum of the field over the
            messages in the step (0.0 when none arrived).
        function: a :class:`RewardFunction` name, or ``module:attr`` naming a callable
            ``fn(agent, observation, action, next_observation) -> float``.
        components: for ``observation_delta_norm``: the observation components it uses (for
            example ``[0, 1]`` for x and y); ``None``: all of them.
    """

    topic: str | None = None
    field: str | None = None
    function: str | None = RewardFunction.ZERO.value
    components: tuple[int, ...] | None = None


@dataclass(frozen=True, slots=True)
class StepBoundary:
    """The step boundary rule.

    Attributes:
        rule: commit topic, driver topic, or fixed period.
        topic: the commit or driver topic.
        field: the commit index field (commit rule only; optional).
        period_ns: the period in nanoseconds of log time (period rule), or of one commit in
            stamp time (target rule: ``commit = floor(stamp / period)``).
        stamp: the ``builtin_interfaces/Time`` field every topic of a target-rule mapping
            carries its commit in (target rule only).
    """

    rule: StepRule
    topic: str | None = None
    field: str | None = None
    period_ns: int | None = None
    stamp: str | None = None


@dataclass(frozen=True, slots=True)
class AgentMapping:
    """One agent's observation, action and reward.

    Attributes:
        name: the agent id.
        observation: observation sources; the observation is their fields concatenated
            (a ``float64`` vector).
        action: logged action sources (optional); without them the action space is
            ``Discrete(1)`` and the logged action is ``0``.
        reward: the reward source.
        low: observation lower bound (every component), ``-inf`` by default.
        high: observation upper bound, ``inf`` by default.
    """

    name: str
    observation: tuple[FieldSource, ...]
    action: tuple[FieldSource, ...] = ()
    reward: RewardSource = field(default_factory=RewardSource)
    low: float = -math.inf
    high: float = math.inf


@dataclass(frozen=True, slots=True)
class TopicMapping:
    """A mapping for an ordinary bag.

    Attributes:
        agents: the agents, in ``possible_agents`` order.
        step: the step boundary rule.
        episode_steps: cut the replay into episodes of this many steps (the last may be
            shorter); ``None``: one episode for the whole bag.
        typestore: the rosbags typestore for types whose definition the bag lacks.
    """

    agents: tuple[AgentMapping, ...]
    step: StepBoundary
    episode_steps: int | None = None
    typestore: str = DEFAULT_TYPESTORE

    def topics(self) -> tuple[str, ...]:
        """Every topic the mapping reads, in first-mention order."""
        names: dict[str, None] = {}
        if self.step.topic is not None:
            names[self.step.topic] = None
        for agent in self.agents:
            for source in (*agent.observation, *agent.action):
                names[source.topic] = None
            if agent.reward.topic is not None:
                names[agent.reward.topic] = None
        return tuple(names)


@dataclass(frozen=True, slots=True)
class RecordedRunMapping:
    """A mapping for a bag written by :class:`~marlspec.replay.BagRecorder`.

    Attributes:
        namespace: the topic prefix the recorder used.
        typestore: the typestore for raw topics the bag has no definitions of.
    """

    namespace: str = DEFAULT_NAMESPACE
    typestore: str = DEFAULT_TYPESTORE


ReplayMapping: TypeAlias = TopicMapping | RecordedRunMapping
"""Either kind of mapping."""


# -- parsing: the untrusted edge -----------------------------------------------------------------


class _Table:
    """A TOML table being parsed, which knows its place in the file for error messages."""

    def __init__(self, data: object, where: str, source: str) -> None:
        if not isinstance(data, Mapping):
            raise ReplayError(f"{source}: {where} must be a table, got {type(data).__name__}")
        self.data: Mapping[str, object] = data
        self.where = where
        self.source = source
        self.used: set[str] = set()

    def fail(self, message: str) -> ReplayError:
        return ReplayError(f"{self.source}: {self.where}: {message}")

    def get(self, key: str, default: object = None) -> object:
        self.used.add(key)
        return self.data.get(key, default)

    def text(self, key: str, default: str | None = None) -> str | None:
        value = self.get(key, default)
        if value is not None and not isinstance(value, str):
            raise self.fail(f"{key} must be a string, got {type(value).__name__} {value!r}")
        return value

    def path(self, key: str, value: object | None = None, *, where: bool = False) -> str:
        text = self.get(key) if value is None else value
        if not isinstance(text, str) or not (_WHERE_PATH if where else _PATH).match(text):
            raise self.fail(
                f"{key} must be a field path such as 'pose.pose.position.x' or "
                f"'transforms[0].transform.translation.x', got {text!r}"
            )
        return text

    def topic(self, key: str) -> str:
        text = self.get(key)
        if not isinstance(text, str) or not _TOPIC.match(text):
            raise self.fail(f"{key} must be a topic name such as '/odom', got {text!r}")
        return text

    def table(self, key: str) -> _Table | None:
        value = self.get(key)
        return None if value is None else _Table(value, f"{self.where}.{key}", self.source)

    def tables(self, key: str) -> list[_Table]:
        value = self.get(key)
        if value is None:
            return []
        if isinstance(value, Mapping):
            value = [value]
        if not isinstance(value, list):
            raise self.fail(f"{key} must be a list of tables ([[{self.where}.{key}]])")
        return [_Table(v, f"{self.where}.{key}[{i}]", self.source) for i, v in enumerate(value)]

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            known = ", ".join(sorted(self.used))
            raise self.fail(f"unknown key(s) {', '.join(map(repr, extra))} (known here: {known})")


def _number(table: _Table, key: str, value: object, *, infinite: tuple[float, ...] = ()) -> float:
    """``value`` as a float: a TOML or YAML number (not a bool) that is not NaN and is finite
    unless it is one of the ``infinite`` values the key allows (an open bound). Every float a
    mapping reads passes here, so none reaches a space, a period or a comparison as NaN."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise table.fail(f"{key} must be a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an integer beyond a float's range (YAML and TOML allow them)
        number = math.inf if value > 0 else -math.inf
    if math.isnan(number):
        raise table.fail(f"{key} must be a number, got NaN")
    if math.isinf(number) and number not in infinite:
        allowed = " or ".join(repr(v) for v in infinite)
        raise table.fail(
            f"{key} must be finite{f' (or {allowed})' if allowed else ''}, got {number!r}"
        )
    return number


def _count(table: _Table, key: str, value: object, least: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise table.fail(f"{key} must be an integer >= {least}, got {value!r}")
    return value


def _encoded_field(table: _Table, value: object) -> str:
    """The key (``len(P)``, ``P[a:b]``, ``vocab(P)``, ``hash(P,N)``) of an inline field table
    such as ``{ length = "ranges" }``."""
    entry = _Table(value, f"{table.where}.fields", table.source)
    kinds = [k for k in _ENCODINGS if k in entry.data]
    if len(kinds) != 1:
        raise entry.fail(
            "a field table names one encoding: { length = P }, { slice = P, start = a, "
            "stop = b }, { vocabulary = P } or { hash = P, buckets = N }"
        )
    kind = kinds[0]
    path = entry.path(kind)
    if kind == "length":
        key = f"len({path})"
    elif kind == "vocabulary":
        key = f"vocab({path})"
    elif kind == "hash":
        key = f"hash({path},{_count(entry, 'buckets', entry.get('buckets'), 1)})"
    else:
        start = _count(entry, "start", entry.get("start", 0), 0)
        stop = _count(entry, "stop", entry.get("stop"), start + 1)
        key = f"{path}[{start}:{stop}]"
    entry.done()
    return key


def _source(table: _Table, lines: _Lines) -> FieldSource:
    topic = table.topic("topic")
    fields = table.get("fields")
    if isinstance(fields, str | Mapping):
        fields = [fields]
    if not isinstance(fields, list) or not fields:
        raise table.fail("fields must be a non-empty list of field paths")
    paths = tuple(
        _encoded_field(table, f) if isinstance(f, Mapping) else table.path("fields", f)
        for f in fields
    )
    where_table = table.table("where")
    where: list[tuple[str, str | int | float | bool]] = []
    where_lines: list[int | None] = []
    if where_table is not None:
        for key, value in where_table.data.items():
            where_table.used.add(key)
            if not isinstance(value, str | int | float | bool):
                raise where_table.fail(f"{key} must be a string, number or boolean")
            if isinstance(value, float):  # NaN equals nothing: the source would never match
                _number(where_table, key, value, infinite=(-math.inf, math.inf))
            where.append((where_table.path(key, key, where=True), value))
            where_lines.append(lines.find(key))
    table.done()
    return FieldSource(
        topic, paths, tuple(where), tuple(where_lines), f"{table.source}: {table.where}"
    )


class _Lines:
    """Finds the line of each ``where`` key in the mapping's text, in document order."""

    def __init__(self, text: str | None) -> None:
        self._lines = [] if text is None else text.splitlines()
        self._after: dict[str, int] = {}

    def find(self, key: str) -> int | None:
        start = self._after.get(key, 0)
        for number in range(start, len(self._lines)):
            line = self._lines[number]
            if f'"{key}"' in line or f"'{key}'" in line or line.lstrip().startswith(key):
                self._after[key] = number + 1
                return number + 1
        return None


def _reward(table: _Table | None) -> RewardSource:
    if table is None:
        return RewardSource()
    function = table.text("function")
    topic = table.get("topic")
    if function is not None:
        if topic is not None or table.get("field") is not None:
            raise table.fail("give either function or topic and field, not both")
        if function not in RewardFunction.__members__.values() and ":" not in function:
            names = ", ".join(f.value for f in RewardFunction)
            raise table.fail(f"function must be one of {names} or module:attr, got {function!r}")
        components = table.get("components")
        if components is not None and (
            function != RewardFunction.OBSERVATION_DELTA_NORM
            or not isinstance(components, list)
            or not components
            or not all(
                isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in components
            )
        ):
            raise table.fail(
                "components must be a non-empty list of observation indices, and only "
                f"observation_delta_norm takes it (got {components!r})"
            )
        table.done()
        return RewardSource(
            function=function, components=None if components is None else tuple(components)
        )
    if topic is None:
        raise table.fail("give function, or topic and field")
    reward = RewardSource(topic=table.topic("topic"), field=table.path("field"), function=None)
    table.done()
    return reward


def _bound(table: _Table, key: str, default: float) -> float:
    """An observation bound: a number, or the open end on its side (``default``)."""
    return _number(table, key, table.get(key, default), infinite=(default,))


def _agent(name: str, table: _Table, lines: _Lines) -> AgentMapping:
    observation = tuple(_source(t, lines) for t in table.tables("observation"))
    if not observation:
        raise table.fail("needs at least one [[...observation]] source")
    action = tuple(_source(t, lines) for t in table.tables("action"))
    low, high = _bound(table, "low", -math.inf), _bound(table, "high", math.inf)
    if low > high:
        raise table.fail(f"low must be at most high, got low = {low!r}, high = {high!r}")
    agent = AgentMapping(name, observation, action, _reward(table.table("reward")), low, high)
    table.done()
    return agent


def _step(table: _Table | None, source: str) -> StepBoundary:
    if table is None:
        raise ReplayError(f"{source}: a topic mapping needs a [step] table (rule = ...)")
    rule_text = table.text("rule")
    try:
        rule = StepRule(rule_text or "")
    except ValueError:
        rules = ", ".join(r.value for r in StepRule)
        raise table.fail(f"rule must be one of {rules}, got {rule_text!r}") from None
    if rule in (StepRule.PERIOD, StepRule.TARGET):
        period = table.get("period")
        if isinstance(period, bool) or not isinstance(period, int | float):
            raise table.fail(f"the {rule} rule needs period = seconds > 0, got {period!r}")
        seconds = _number(table, "period", period)
        if seconds <= 0:
            raise table.fail(f"the {rule} rule needs period = seconds > 0, got {period!r}")
        if seconds * 1e9 > _INT64_MAX:  # log times and stamps are int64 ns
            raise table.fail(f"period must be at most {_INT64_MAX} ns (292 years), got {period!r}")
        period_ns = round(seconds * 1e9)
        if period_ns < 1:
            raise table.fail(f"period must be at least 1 ns, got {period!r}")
        if rule is StepRule.PERIOD:
            boundary = StepBoundary(rule, period_ns=period_ns)
        else:
            boundary = StepBoundary(
                rule,
                topic=table.topic("topic"),
                period_ns=period_ns,
                stamp=table.path("stamp", table.get("stamp", "header.stamp")),
            )
    else:
        topic = table.topic("topic")
        field_path = (
            table.path("field") if rule is StepRule.COMMIT and "field" in table.data else None
        )
        boundary = StepBoundary(rule, topic=topic, field=field_path)
    table.done()
    return boundary


def parse_mapping(
    data: Mapping[str, object], source: str = "<mapping>", text: str | None = None
) -> ReplayMapping:
    """The mapping ``data`` (a parsed TOML or YAML document, from ``text`` when given: its
    lines are kept for errors about ``where`` values) describes.

    Raises:
        ReplayError: naming the key that is wrong and what was expected.
    """
    root = _Table(data, "top level", source)
    version = root.get("version", MAPPING_VERSION)
    if version != MAPPING_VERSION:
        raise root.fail(f"version must be {MAPPING_VERSION}, got {version!r}")
    typestore = root.text("typestore", DEFAULT_TYPESTORE) or DEFAULT_TYPESTORE
    recorded = root.table("recorded")
    if recorded is not None:
        namespace = recorded.text("namespace", DEFAULT_NAMESPACE) or DEFAULT_NAMESPACE
        recorded.done()
        for key in ("agents", "step", "episode"):
            if key in root.data:
                raise root.fail(f"a [recorded] mapping takes no [{key}] table")
        root.done()
        return RecordedRunMapping(namespace.rstrip("/") or DEFAULT_NAMESPACE, typestore)
    agents_table = root.table("agents")
    if agents_table is None or not agents_table.data:
        raise root.fail(
            "needs [agents.NAME] tables (or a [recorded] table for a marlspec recording)"
        )
    agents = []
    lines = _Lines(text)
    for name in agents_table.data:
        agents_table.used.add(name)
        agents.append(
            _agent(name, _Table(agents_table.data[name], f"agents.{name}", source), lines)
        )
    step = _step(root.table("step"), source)
    episode_steps = None
    episode = root.table("episode")
    if episode is not None:
        steps = episode.get("steps")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise episode.fail(f"steps must be a positive integer, got {steps!r}")
        episode_steps = steps
        episode.done()
    root.done()
    return TopicMapping(tuple(agents), step, episode_steps, typestore)


def _yaml_problem(err: Any) -> str:
    """PyYAML's problem and where it is, on one line: ``... (at line L, column C)``, as
    tomllib says it (PyYAML's marks count from 0)."""
    problem = getattr(err, "problem", None)
    mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
    if problem is None:
        text = str(err).strip()
        return text.splitlines()[0] if text else type(err).__name__
    context = getattr(err, "context", None)
    where = "" if mark is None else f" (at line {mark.line + 1}, column {mark.column + 1})"
    return f"{context + ': ' if context else ''}{problem}{where}"


def _strict_loader(yaml: Any) -> Any:
    """PyYAML's ``SafeLoader`` held to what TOML allows: a key given twice (``safe_load`` keeps
    the last: a mapping whose agent's first ``observation`` was dropped replayed and passed),
    a key that is no string (``1:``, ``true:`` and ``~:`` named agents ``1``, ``True`` and
    ``None``; ``1`` and ``true`` were one agent), a merge key (``<<``) and an alias (``*a``: a
    553-byte file of nested aliases grew to gigabytes) are refused, each at its line."""
    ComposerError, ConstructorError = yaml.composer.ComposerError, yaml.constructor.ConstructorError

    class StrictLoader(yaml.SafeLoader):  # type: ignore[misc]
        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                mark = self.peek_event().start_mark
                raise ComposerError(
                    None, None, "an alias (*name) is not allowed: write the value out", mark
                )
            return super().compose_node(parent, index)

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            seen: set[str] = set()
            for key_node, _ in node.value:
                mark = key_node.start_mark
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise ConstructorError(None, None, "a merge key (<<) is not allowed", mark)
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, str):
                    raise ConstructorError(
                        None, None, f"keys must be strings, got {type(key).__name__} {key!r}", mark
                    )
                if key in seen:
                    raise ConstructorError(None, None, f"the key {key!r} is given twice", mark)
                seen.add(key)
            return super().construct_mapping(node, deep=deep)

    return StrictLoader


def mapping_code(path: str | Path | None) -> tuple[str, ...]:
    """The user code the mapping file at ``path`` names (``module:attr`` reward functions), to be
    imported only in a supervised child; ``()`` for no mapping.

    Raises:
        ReplayError: the mapping cannot be read.
    """
    if path is None:
        return ()
    mapping = load_mapping(path)
    names = (getattr(agent.reward, "function", None) for agent in getattr(mapping, "agents", ()))
    return tuple(dict.fromkeys(n for n in names if isinstance(n, str) and ":" in n))


def load_mapping(path: str | Path) -> ReplayMapping:
    """Read a mapping file: ``.toml`` (tomllib), or ``.yaml``/``.yml`` when PyYAML is installed.

    Raises:
        ReplayError: for a missing or unreadable file, invalid syntax, or an invalid mapping,
            with one line that names the file and the problem.
    """
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8-sig")  # a BOM (some Windows editors) skipped
    except FileNotFoundError:
        raise ReplayError(f"mapping file {str(file)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ReplayError(f"cannot read mapping file {str(file)!r}: {err}") from err
    data: Any
    if file.suffix.lower() in (".yaml", ".yml"):
        try:
            yaml: Any = importlib.import_module("yaml")  # optional, untyped: not a dependency
        except ImportError:
            raise ReplayError(
                f"{file}: YAML mappings need PyYAML (pip install pyyaml); or write it as TOML"
            ) from None
        try:
            data = yaml.load(text, Loader=_strict_loader(yaml))
        except yaml.YAMLError as err:
            raise ReplayError(f"{file}: invalid YAML: {_yaml_problem(err)}") from err
    else:
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ReplayError(f"{file}: invalid TOML: {err}") from err
    if not isinstance(data, Mapping):
        raise ReplayError(f"{file}: a mapping file must hold a table at the top level")
    return parse_mapping(data, str(file), text)
