"""The sources of a topic mapping: checked against the bag, decoded once, as numeric series.

:func:`check_sources` resolves every topic and field path before a message is read (BAG-2,
BAG-3); :class:`Decoded` decodes each replayed topic at most once (fixed-layout types in one
vectorized pass, types with strings and sequences by layout group, the rest through rosbags);
:func:`series` turns a source into its values in replay order, from the tables where they
serve and from rosbags' objects (:func:`object_series`, the definition) otherwise.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from marlspec.checks.findings import Finding

from .bag import Bag, Message
from .errors import ReplayError
from .fastcdr import fixed_layout, frombuffer_messages
from .fields import FieldInfo, compile_getter, compile_match, resolve, vocabulary_of
from .mapping import FieldSource, StepRule, TopicMapping
from .varcdr import Group, layout_groups

__all__ = ["Decoded", "Series", "check_sources", "object_series", "series"]

Floats = npt.NDArray[np.float64]
Ints = npt.NDArray[np.int64]


@dataclass(slots=True)
class Series:
    """One source's values in replay order: ``keys`` (rank or log time) and ``rows``."""

    keys: Ints
    rows: Floats


def check_sources(
    bag: Bag, mapping: TopicMapping
) -> tuple[dict[tuple[str, str], FieldInfo], list[Finding]]:
    """BAG-2 and BAG-3 before any message is read: resolved paths, and what is wrong."""
    findings: list[Finding] = []
    topics = mapping.topics()
    for topic in topics:
        if topic not in bag.topics:
            have = ", ".join(sorted(bag.topics)) or "none"
            findings.append(
                Finding(
                    "BAG-2",
                    f"the mapping reads topic {topic}, which the bag lacks (its topics: {have})",
                )
            )
        elif topic in bag.ambiguous:
            types = ", ".join(sorted(bag.ambiguous[topic]))
            findings.append(
                Finding(
                    "BAG-2",
                    f"topic {topic} is recorded with several types ({types}); "
                    "replay needs one type per topic",
                )
            )
    findings += bag.format_findings(t for t in topics if t in bag.topics)
    findings += bag.require_types(t for t in topics if t in bag.topics)
    if findings:
        return {}, findings
    resolved: dict[tuple[str, str], FieldInfo] = {}
    fielddefs = bag.typestore.fielddefs

    def need(
        topic: str, path: str, what: str, *, numeric: bool = True, integer: bool = False
    ) -> None:
        msgtype = bag.topics[topic].msgtype
        info = resolve(fielddefs, msgtype, path, where=not numeric)
        if isinstance(info, str):
            findings.append(Finding("BAG-2", f"{what}: {topic} ({msgtype}): {info}"))
        elif numeric and not info.numeric:
            findings.append(
                Finding(
                    "BAG-2", f"{what}: {topic} ({msgtype}): {path} is a {info.base}, not a number"
                )
            )
        elif integer and not info.integer:
            findings.append(
                Finding(
                    "BAG-2",
                    f"{what}: {topic} ({msgtype}): {path} must be one integer "
                    f"(a commit index), it is {info.size} x {info.base}",
                )
            )
        else:
            resolved[(topic, path)] = info

    for agent in mapping.agents:
        for kind, sources in (("observation", agent.observation), ("action", agent.action)):
            for source in sources:
                for path in source.fields:
                    need(source.topic, path, f"{agent.name} {kind}")
                for number, (path, value) in enumerate(source.where):
                    need(source.topic, path, f"{agent.name} {kind} where", numeric=False)
                    info = resolved.get((source.topic, path))
                    if info is not None:
                        _check_where_value(source, number, info, value)
        reward = agent.reward
        if reward.topic is not None and reward.field is not None:
            need(reward.topic, reward.field, f"{agent.name} reward")
            info = resolved.get((reward.topic, reward.field))
            if info is not None and info.size != 1:
                findings.append(
                    Finding(
                        "BAG-2",
                        f"{agent.name} reward: {reward.field} is {info.size} numbers; "
                        "a reward field must be one number",
                    )
                )
    step = mapping.step
    if step.rule is StepRule.COMMIT and step.topic is not None and step.field is not None:
        need(step.topic, step.field, "step commit index", integer=True)
    if step.rule is StepRule.TARGET:  # every topic is matched by the commit of its stamp
        stamp = step.stamp or "header.stamp"
        for topic in topics:
            for part in ("sec", "nanosec"):
                before = len(findings)
                need(topic, f"{stamp}.{part}", "target rule commit stamp", integer=True)
                if len(findings) > before:
                    break  # one finding per topic
    return resolved, findings


def _check_where_value(
    source: FieldSource, number: int, info: FieldInfo, value: str | int | float | bool
) -> None:
    """A ``where`` value that can never equal its field is a mapping error (exit 2), naming
    its line, rather than a source that silently matches nothing.

    Raises:
        ReplayError: the value's type does not fit the field's.
    """
    if info.text:
        fits, wanted = isinstance(value, str), "a string"
    elif info.base == "bool" and info.size == 1:
        fits, wanted = isinstance(value, bool), "a boolean (true or false)"
    elif info.integer:
        fits, wanted = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif info.numeric and info.size == 1:
        fits, wanted = isinstance(value, int | float) and not isinstance(value, bool), "a number"
    else:
        fits, wanted = False, "one string, number or boolean field (not an array)"
    if fits:
        return
    lines = source.where_lines
    line = lines[number] if number < len(lines) else None
    where = source.source or "mapping"
    at = f" (line {line})" if line is not None else ""
    path = source.where[number][0]
    raise ReplayError(
        f"{where}: where {path!r} = {value!r}{at}: {source.topic} {path} is "
        f"{info.size} x {info.base}, so the value must be {wanted}"
    )


class Decoded:
    """The messages of the replayed topics, each decoded at most once: fixed-layout topics in
    one vectorized pass (:mod:`~marlspec.replay.fastcdr`), the others through rosbags."""

    def __init__(self, bag: Bag, messages: Sequence[Message]) -> None:
        self._bag = bag
        self._messages = messages
        by_topic: dict[str, list[int]] = {}
        for rank, (_, topic, _) in enumerate(messages):
            by_topic.setdefault(topic, []).append(rank)
        self._ranks = {t: np.array(r, dtype=np.int64) for t, r in by_topic.items()}
        self._objects: dict[str, list[Any]] = {}
        self._tables: dict[str, np.ndarray | None] = {}
        self._groups: dict[str, tuple[bool, list[Group] | None]] = {}
        self._times: dict[str, Ints] = {}

    def ranks(self, topic: str) -> Ints:
        """Positions of the topic's messages in replay order."""
        return self._ranks.get(topic, np.zeros(0, dtype=np.int64))

    def times(self, topic: str) -> Ints:
        """Log times of the topic's messages."""
        times = self._times.get(topic)
        if times is None:
            messages = self._messages
            times = np.array([messages[r][0] for r in self.ranks(topic).tolist()], np.int64)
            self._times[topic] = times
        return times

    def table(self, topic: str) -> np.ndarray | None:
        """The topic as one structured array when its type has a fixed CDR layout."""
        if topic not in self._tables:
            layout = fixed_layout(self._bag.typestore.fielddefs, self._bag.topics[topic].msgtype)
            messages = self._messages
            self._tables[topic] = (
                None
                if layout is None
                else frombuffer_messages(
                    [messages[r][2] for r in self.ranks(topic).tolist()], layout
                )
            )
        return self._tables[topic]

    def groups(self, topic: str) -> tuple[bool, list[Group] | None]:
        """``(fixed, groups)``: the topic as one table when its type has a fixed layout
        (``fixed``), else split into layout groups (:mod:`~marlspec.replay.varcdr`);
        ``None`` when rosbags must decode it."""
        known = self._groups.get(topic)
        if known is None:
            table = self.table(topic)
            if table is not None:
                known = (True, [Group(np.arange(len(table), dtype=np.int64), table, {})])
            else:
                store = self._bag.typestore
                messages = self._messages
                known = (
                    False,
                    layout_groups(
                        [messages[r][2] for r in self.ranks(topic).tolist()],
                        self._bag.topics[topic].msgtype,
                        store.fielddefs,
                        store.deserialize_cdr,
                        store.max_sequence_length,
                    ),
                )
            self._groups[topic] = known
        return known

    def objects(self, topic: str) -> list[Any]:
        """The topic's messages deserialized by rosbags."""
        objects = self._objects.get(topic)
        if objects is None:
            msgtype = self._bag.topics[topic].msgtype
            decode = self._bag.typestore.deserialize_cdr
            ranks = self.ranks(topic).tolist()
            try:
                objects = [decode(self._messages[r][2], msgtype) for r in ranks]
            except Exception:
                for r in ranks:  # find the culprit for the finding (raises BAG-1)
                    self._bag.decode(self._messages[r], msgtype)
                raise
            self._objects[topic] = objects
        return objects


def _column(table: np.ndarray, path: str) -> Floats | None:
    """The numbers ``path`` names in a structured table, as an ``(n, size)`` float array;
    ``None`` when the table has no such field, or the index is past an array's end."""
    names = table.dtype.names or ()
    if path in names:
        column = table[path]
    else:
        name, _, index = path.rpartition("[")
        if not name or not index.endswith("]") or name not in names:
            return None
        column = table[name]
        number = int(index[:-1])
        if column.ndim != 2 or number >= column.shape[1]:
            return None
        column = column[:, number]
    return np.asarray(column, dtype=np.float64).reshape(len(table), -1)


def _not_columns(paths: Sequence[str]) -> bool:
    # an encoding, a slice, any element: not a column of a table
    return any(c in path for path in paths for c in "(:*,")


def _text_match(group: Group, path: str, value: str) -> npt.NDArray[np.bool_] | None:
    """Rows whose string at ``path`` is ``value`` (``None``: ``path`` is no string here)."""
    size = group.texts.get(path)
    if size is None:
        return None
    data = value.encode()
    if len(data) != size:
        return np.zeros(len(group.table), dtype=bool)
    if not size:
        return np.ones(len(group.table), dtype=bool)
    wanted = np.frombuffer(data, dtype=np.uint8)
    found: npt.NDArray[np.bool_] = np.all(group.table[path] == wanted, axis=1)
    return found


def _past_an_end(group: Group, fixed: bool, path: str) -> bool:
    """Whether ``path``, absent from the group's table, is one past the end of a sequence of
    these messages (else the path is no column here, and rosbags must decode the topic).

    The mapping was resolved against the type, so in a variable layout an absent indexed
    path is a sequence too short in these messages: rosbags' objects say so with an
    IndexError (the row gives no value, a ``where`` does not match)."""
    return not fixed and "[" in path and path not in group.texts


_NO_ROWS = (np.zeros(0, dtype=np.int64), np.zeros((0, 0), dtype=np.float64))


def _group_rows(
    group: Group, fixed: bool, source: FieldSource, paths: Sequence[str]
) -> tuple[Ints, Floats] | None:
    """The positions and rows of the group's messages that give every path and match its
    ``where``; ``None`` when rosbags must decode the topic."""
    table = group.table
    columns = []
    for path in paths:
        column = None if path in group.texts else _column(table, path)
        if column is None:
            return _NO_ROWS if _past_an_end(group, fixed, path) else None
        columns.append(column)
    mask = np.ones(len(table), dtype=bool)
    for path, value in source.where:
        if isinstance(value, str):
            found = _text_match(group, path, value)
        else:
            column = None if path in group.texts else _column(table, path)
            found = None if column is None else column[:, 0] == float(value)
        if found is None:
            absent = path not in (table.dtype.names or ()) and path not in group.texts
            return _NO_ROWS if absent and _past_an_end(group, fixed, path) else None
        mask &= found
    return group.positions[mask], np.concatenate(columns, axis=1)[mask]


def _fast_series(
    decoded: Decoded, source: FieldSource, paths: Sequence[str], by_time: bool
) -> Series | None:
    if _not_columns([*paths, *(p for p, _ in source.where)]):
        return None
    fixed, groups = decoded.groups(source.topic)
    if groups is None:
        return None
    parts = []
    for group in groups:
        got = _group_rows(group, fixed, source, paths)
        if got is None:
            return None
        if len(got[0]):
            parts.append(got)
    if not parts:
        return None  # nothing matched: rosbags' path says the same, with its own width
    if len({rows.shape[1] for _, rows in parts}) != 1:
        return None
    positions = np.concatenate([p for p, _ in parts])
    rows = np.concatenate([r for _, r in parts])
    order = np.argsort(positions, kind="stable")
    positions, rows = positions[order], rows[order]
    keys = (decoded.times(source.topic) if by_time else decoded.ranks(source.topic))[positions]
    return Series(np.ascontiguousarray(keys), np.ascontiguousarray(rows))


def series(
    decoded: Decoded,
    source: FieldSource,
    paths: Sequence[str],
    resolved: Mapping[tuple[str, str], FieldInfo],
    by_time: bool,
) -> Series:
    fast = _fast_series(decoded, source, paths, by_time)
    if fast is not None:
        return fast
    return object_series(decoded, source, paths, resolved, by_time)


def object_series(
    decoded: Decoded,
    source: FieldSource,
    paths: Sequence[str],
    resolved: Mapping[tuple[str, str], FieldInfo],
    by_time: bool,
) -> Series:
    """:func:`series` from the messages rosbags deserialized (what the tables must equal)."""
    infos = [resolved[(source.topic, p)] for p in paths]
    vocabularies = {
        i.path: vocabulary_of(i, decoded.objects(source.topic))
        for i in infos
        if i.encoding == "vocab"
    }
    get = compile_getter(infos, vocabularies)
    match = compile_match([(resolved[(source.topic, p)], v) for p, v in source.where])
    ranks = decoded.ranks(source.topic).tolist()
    times = decoded.times(source.topic).tolist()
    keys: list[int] = []
    rows: list[list[float]] = []
    for position, message in enumerate(decoded.objects(source.topic)):
        if match is not None and not match(message):
            continue
        try:
            row = get(message)
        except IndexError:  # an indexed sequence too short in this message: not a value
            continue
        keys.append(times[position] if by_time else ranks[position])
        rows.append(row)
    width = sum(resolved[(source.topic, p)].size for p in paths)
    return Series(
        np.array(keys, dtype=np.int64),
        np.array(rows, dtype=np.float64).reshape(len(rows), width),
    )
