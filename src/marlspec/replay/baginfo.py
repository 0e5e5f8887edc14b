"""What is in a bag (``marlspec bag info``), and a starting mapping (``marlspec bag mapping``).

:func:`bag_summary` reads every message of the bag once (only log times are kept) and describes
each topic: type, messages the metadata lists and the storage holds, rate, QoS, whether its type
has a fixed CDR layout (decoded in one vectorized pass) and a header, and its numeric field
paths. :func:`starting_mapping` writes a TOML mapping from it that replays as written: the guessed
driver topic's first numeric field is the observation, every other numeric field is listed,
commented out.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .bag import CDR, Bag, _one_line, bag_violation
from .fastcdr import fixed_layout
from .order import stamp_reader

__all__ = [
    "BagSummary",
    "TopicSummary",
    "bag_summary",
    "numeric_paths",
    "starting_mapping",
    "string_paths",
]

_NUMERIC = frozenset(
    {
        *("bool", "byte", "char", "octet", "int8", "uint8", "int16", "uint16", "int32"),
        *("uint32", "int64", "uint64", "float32", "float64"),
    }
)
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4  # rosbags Nodetype values


@dataclass(frozen=True, slots=True)
class TopicSummary:
    """One topic of a bag.

    Attributes:
        name: the topic.
        msgtype: its message type (``"a, b"`` when recorded with several).
        count: messages the bag's metadata lists.
        read: messages the storage holds (what a replay reads).
        first_ns, last_ns: log times of its first and last message (``None``: no message).
        qos: the offered QoS profiles the bag lists.
        fixed_layout: the type has a fixed CDR layout (no strings or sequences).
        header: the type has a top-level ``std_msgs/msg/Header`` (ties replay by its stamp).
        defined: the type has a definition (the bag's, or the typestore's).
        fields: numeric field paths (``name[0]``: the first element of a sequence).
        strings: string field paths (for ``where`` conditions).
        type_problem: why the type has no usable definition (BAG-3 when replayed): none, one
            that does not parse, two that differ; empty when it has one.
        decode_problem: why its first message does not deserialize with the definition in use
            (BAG-1 when replayed; a stub definition such as rosbag2's ``talker`` test bag
            stores); empty when it does. Such a topic offers no field to a mapping.
        serialization: the serialization formats its connections declare (``cdr``; another
            is BAG-1 when replayed, and the topic offers no field to a mapping).
    """

    name: str
    msgtype: str
    count: int
    read: int
    first_ns: int | None
    last_ns: int | None
    qos: tuple[Mapping[str, Any], ...]
    fixed_layout: bool
    header: bool
    defined: bool
    fields: tuple[str, ...]
    strings: tuple[str, ...] = ()
    type_problem: str = ""
    decode_problem: str = ""
    serialization: str = "cdr"

    @property
    def rate_hz(self) -> float | None:
        """Messages per second between the first and the last (``None`` below two)."""
        if self.first_ns is None or self.last_ns is None or self.last_ns <= self.first_ns:
            return None
        return (self.read - 1) / ((self.last_ns - self.first_ns) / 1e9)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.msgtype,
            "count": self.count,
            "read": self.read,
            "rate_hz": self.rate_hz,
            "first_ns": self.first_ns,
            "last_ns": self.last_ns,
            "qos": [dict(q) for q in self.qos],
            "fixed_layout": self.fixed_layout,
            "header": self.header,
            "defined": self.defined,
            "numeric_fields": list(self.fields),
            "serialization_format": self.serialization,
        }


@dataclass(frozen=True, slots=True)
class BagSummary:
    """A bag: its storage, time span and topics (sorted by name)."""

    path: str
    storage: str
    start_ns: int | None
    end_ns: int | None
    topics: tuple[TopicSummary, ...]
    notices: tuple[str, ...] = ()
    """How the bag was read: a cut mcap (BAG-8), a missing metadata.yaml or QoS that differ
    from the storage's (BAG-10)."""

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def messages(self) -> int:
        return sum(t.read for t in self.topics)

    @property
    def warnings(self) -> tuple[str, ...]:
        """What a replay of this bag would trip over."""
        out = []
        out += list(self.notices)
        for t in self.topics:
            if t.read != t.count:
                out.append(
                    f"{t.name}: the metadata lists {t.count} message(s), the storage holds "
                    f"{t.read} (a metadata.yaml that disagrees with its data file: BAG-1)"
                )
            if t.serialization != CDR:
                out.append(
                    f"{t.name}: recorded with serialization format {t.serialization!r}, not "
                    f"{CDR!r}: its bytes are not CDR, and a replay decodes CDR only (BAG-1 if "
                    "replayed)"
                )
            if ", " in t.msgtype:  # recorded with several types: none is "the" definition
                out.append(
                    f"{t.name}: recorded with several types ({t.msgtype}); a replay needs one "
                    "type per topic (BAG-2 if replayed)"
                )
            elif t.type_problem:
                out.append(f"{t.type_problem} (BAG-3 if replayed)")
            elif t.decode_problem:
                out.append(f"{t.decode_problem} (BAG-1 if replayed)")
            elif not t.defined:
                out.append(f"{t.name}: no definition of {t.msgtype} (BAG-3 if replayed)")
        return tuple(out)

    def to_json(self) -> dict[str, Any]:
        return {
            "bag": self.path,
            "storage": self.storage,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "messages": self.messages,
            "topics": [t.to_json() for t in self.topics],
            "warnings": list(self.warnings),
        }


def numeric_paths(fielddefs: Mapping[str, Any], msgtype: str) -> list[str]:
    """Every numeric field path of ``msgtype`` that a mapping accepts: scalars, fixed-size arrays
    of numbers (the whole array), and the first element of sequences (``name[0]``)."""
    return _paths(fielddefs, msgtype, "", 0, _NUMERIC)


def string_paths(fielddefs: Mapping[str, Any], msgtype: str) -> list[str]:
    """Every string field path of ``msgtype`` (for ``where`` conditions)."""
    return _paths(fielddefs, msgtype, "", 0, frozenset({"string", "wstring"}))


def _paths(
    fielddefs: Mapping[str, Any], msgtype: str, prefix: str, depth: int, bases: frozenset[str]
) -> list[str]:
    definition = fielddefs.get(msgtype)
    if definition is None or depth > 8:
        return []
    out: list[str] = []
    for name, node in definition[1]:
        path = f"{prefix}{name}"
        kind = node[0]
        if kind == _BASE:
            if node[1][0] in bases:
                out.append(path)
        elif kind == _NAME:
            out += _paths(fielddefs, node[1], f"{path}.", depth + 1, bases)
        elif kind in (_ARRAY, _SEQUENCE):
            inner = node[1][0]
            if inner[0] == _BASE:
                if inner[1][0] in bases:
                    whole = kind == _ARRAY and inner[1][0] in _NUMERIC
                    out.append(path if whole else f"{path}[0]")
            elif inner[0] == _NAME:
                out += _paths(fielddefs, inner[1], f"{path}[0].", depth + 1, bases)
    return out


def _qos(profile: Any) -> dict[str, Any]:
    def name(value: Any) -> Any:
        return getattr(value, "name", value).lower() if value is not None else None

    return {
        "reliability": name(getattr(profile, "reliability", None)),
        "durability": name(getattr(profile, "durability", None)),
        "history": name(getattr(profile, "history", None)),
        "depth": getattr(profile, "depth", None),
    }


def bag_summary(bag: Bag) -> BagSummary:
    """Describe ``bag``, reading each message's log time once.

    Raises:
        ContractViolation: BAG-1 when the storage cannot be read, an mcap file fails a CRC,
            or its summary does not describe its data section (as a replay would).
    """
    bag.check_crcs()
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    read: dict[str, int] = {}
    sample: dict[str, bytes] = {}  # each topic's first message, decoded once below
    reader = bag.reader
    try:
        for connection, t, raw in bag.raw_messages():
            topic = connection.topic
            read[topic] = read.get(topic, 0) + 1
            sample.setdefault(topic, raw)
            if topic not in first or t < first[topic]:
                first[topic] = t
            if topic not in last or t > last[topic]:
                last[topic] = t
    except Exception as err:
        raise bag_violation(f"reading {bag.path} failed: {_one_line(err)}") from err
    qos: dict[str, list[dict[str, Any]]] = {}
    for connection in reader.connections:
        profiles = getattr(connection.ext, "offered_qos_profiles", None) or []
        qos.setdefault(connection.topic, []).extend(_qos(p) for p in profiles)
    fielddefs = bag.typestore.fielddefs
    decode = bag.typestore.deserialize_cdr
    topics = []
    for name in sorted(bag.topics):
        info = bag.topics[name]
        several = bag.ambiguous.get(name)
        msgtype = ", ".join(sorted(several)) if several else info.msgtype
        problems = [] if several else bag.require_types([name])
        defined = not several and not problems
        formats = sorted(bag.formats.get(name, ()))
        serialization = ", ".join(formats) if formats else CDR
        unreadable = (
            _decode_problem(decode, name, info.msgtype, sample)
            if defined and serialization == CDR
            else ""
        )
        offered = defined and not unreadable and serialization == CDR
        topics.append(
            TopicSummary(
                name,
                msgtype,
                info.count,
                read.get(name, 0),
                first.get(name),
                last.get(name),
                tuple(qos.get(name, ())),
                defined and fixed_layout(fielddefs, info.msgtype) is not None,
                defined and stamp_reader(fielddefs, info.msgtype, decode) is not None,
                defined,
                tuple(numeric_paths(fielddefs, info.msgtype)) if offered else (),
                tuple(string_paths(fielddefs, info.msgtype)) if offered else (),
                problems[0].message if problems else "",
                unreadable,
                serialization,
            )
        )
    starts = list(first.values())
    ends = list(last.values())
    return BagSummary(
        str(bag.path),
        bag.storage.value,
        min(starts) if starts else None,
        max(ends) if ends else None,
        tuple(topics),
        tuple(f"{f.message} ({f.clause} if replayed)" for f in bag.load_findings(bag.topics)),
    )


def _decode_problem(
    decode: Callable[[bytes, str], Any], topic: str, msgtype: str, sample: Mapping[str, bytes]
) -> str:
    """Why ``topic``'s first message does not deserialize as ``msgtype`` (empty: it does, or
    the topic has none). A mapping built on such a topic fails its replay at the first message
    (rosbags refuses it: "CDR message size mismatch")."""
    raw = sample.get(topic)
    if raw is None:
        return ""
    try:
        decode(raw, msgtype)
    except Exception as err:  # rosbags' error for bytes its definition does not describe
        return (
            f"{topic}: its first message does not deserialize as {msgtype} with the definition "
            f"in use ({_one_line(err)}); a bag that stores a stub definition needs "
            "--prefer-typestore or --types"
        )
    return ""


def _is_command(topic: TopicSummary) -> bool:
    return "cmd" in topic.name.rsplit("/", 1)[-1] or topic.msgtype.startswith(
        "geometry_msgs/msg/Twist"
    )


def _driver(summary: BagSummary) -> TopicSummary | None:
    """The highest-rate topic with a header and a numeric field (ties: the name), else the
    highest-rate topic with a numeric field."""
    usable = [t for t in summary.topics if t.fields and t.read >= 2]

    def rate(t: TopicSummary) -> float:
        return t.rate_hz or 0.0

    stamped = [t for t in usable if t.header and not _is_command(t)]
    for pool in (stamped, usable):
        if pool:
            return max(pool, key=lambda t: (rate(t), t.read, [-ord(c) for c in t.name]))
    return None


def _observed(topic: TopicSummary) -> str:
    """The field the starting mapping observes: the first one outside the header."""
    outside = [f for f in topic.fields if not f.startswith("header.")]
    return (outside or list(topic.fields))[0]


def _quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _field_lines(fields: Sequence[str], active: str | None) -> list[str]:
    return [f"  {_quote(path)}," if path == active else f"  # {_quote(path)}," for path in fields]


def _rate_text(topic: TopicSummary) -> str:
    rate = topic.rate_hz
    return "one message" if rate is None else f"{rate:.4g} Hz"


def starting_mapping(summary: BagSummary, agent: str = "robot") -> str:
    """A TOML mapping for the bag that loads and replays as written.

    Raises:
        ValueError: the bag has no topic with a numeric field and two messages.
    """
    driver = _driver(summary)
    if driver is None:
        raise ValueError(
            "the bag has no topic with a numeric field and at least two messages to step on"
        )
    active = _observed(driver)
    why = "the highest-rate topic with a header" if driver.header else "the highest-rate topic"
    lines = [
        f"# A starting replay mapping for {summary.path} ({summary.storage}, "
        f"{summary.duration_s:.3f} s), written by `marlspec bag mapping`.",
        "# It replays as written: one observation field of the step topic. Uncomment the fields",
        "# to observe, move command fields to an action source, and see docs/replay.md",
        "# (Mappings) for every key.",
        "version = 1",
        "",
        "[step]",
        'rule = "driver"',
        f"topic = {_quote(driver.name)}  # guessed: {why} ({_rate_text(driver)})",
        "",
        "# [episode]",
        "# steps = 100",
        "",
        f"[agents.{agent}]",
        'reward = { function = "zero" }',
        "",
    ]

    def block(topic: TopicSummary, kind: str, live: bool) -> list[str]:
        head = f"# {topic.name}: {topic.msgtype}, {topic.read} message(s), {_rate_text(topic)}" + (
            ", header" if topic.header else ""
        )
        notes = []
        if any("[0]" in f for f in topic.fields):
            notes.append("# `[0]`: a sequence's first element")
        if topic.strings:
            notes.append(
                "# strings (for `where`, or a field { vocabulary = P } / { hash = P, buckets = N }"
                "): " + ", ".join(topic.strings[:6])
            )
        body = [
            f"[[agents.{agent}.{kind}]]",
            f"topic = {_quote(topic.name)}",
            "fields = [",
            *_field_lines(topic.fields, active if live else None),
            "]",
        ]
        if not live:
            body = [line if line.startswith("  #") else f"# {line}" for line in body]
        return [head, *notes, *body, ""]

    lines += block(driver, "observation", True)
    for topic in summary.topics:
        if topic is driver:
            continue
        if topic.serialization != CDR:
            lines += [
                f"# {topic.name}: {topic.msgtype} is recorded as {topic.serialization!r}, not "
                "CDR (not mappable)",
                "",
            ]
        elif not topic.defined:
            lines += [
                f"# {topic.name}: {topic.msgtype} has no usable definition (not mappable)",
                "",
            ]
        elif not topic.fields and topic.strings:
            lines += [
                f"# {topic.name}: {topic.msgtype} has no numeric field; its strings map as "
                f'fields = [{{ vocabulary = "{topic.strings[0]}" }}] (or {{ hash = ..., '
                "buckets = N }): " + ", ".join(topic.strings[:6]),
                "",
            ]
        elif not topic.fields:
            lines += [f"# {topic.name}: {topic.msgtype} has no numeric field", ""]
        else:
            lines += block(topic, "action" if _is_command(topic) else "observation", False)
    return "\n".join(lines).rstrip() + "\n"
