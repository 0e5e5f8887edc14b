"""An open rosbag2 bag for replay: its typestore, and its messages in a deterministic order.

Replay order (spec BAG-9, :mod:`~marlspec.replay.order`): log time (the bag's receive timestamp,
ns), then the header stamp where the type has one, then the topic name, then the serialized
bytes. The last three only break ties in log time, and they depend on nothing but the data, so a
bag and its copy in the other storage (or re-written in another order) replay identically.
rosbags yields messages sorted by time with ties in write order, but that is not a documented
guarantee, so replay sorts itself.

Every failure of rosbags while opening or reading becomes a BAG-1 finding (raised as
:class:`~marlspec.errors.ContractViolation`); a path that is not a bag at all is a
:class:`~marlspec.replay.ReplayError`. How a path becomes a :class:`Bag` (storage, metadata,
scan, salvage) is :mod:`~marlspec.replay.bagopen` (:func:`~marlspec.replay.bagopen.open_bag`).
"""

from __future__ import annotations

import enum
import operator
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from marlspec.checks.findings import Finding
from marlspec.errors import ContractViolation

from .bagdefs import bag_definitions
from .errors import ReplayError
from .mcapcheck import mcap_error
from .msgs import marlspec_types
from .order import StampReader, chronological, stamp_reader
from .salvage import SalvagedReader, mcap_files
from .storage_read import FilesReader, storage_files, storage_messages
from .typedefs import TypeChoice, load_msg_files, nesting_problem, used_types

if TYPE_CHECKING:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys.store import Typestore

__all__ = ["ORDER_KEY", "Bag", "Message", "Storage", "TopicInfo"]

Message = tuple[int, str, bytes]
"""``(log time ns, topic, serialized bytes)``."""

ORDER_KEY = operator.itemgetter(0, 1, 2)
"""Log time, then topic name, then serialized bytes: the replay order of messages whose log times
differ or whose types have no header; ties between stamped messages go by stamp first
(:func:`~marlspec.replay.order.chronological`)."""

CDR = "cdr"
"""The one serialization format a replay decodes."""


class Storage(enum.StrEnum):
    """rosbag2 storage plugins."""

    MCAP = "mcap"
    SQLITE3 = "sqlite3"


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a bag: its message type and the count its metadata gives."""

    name: str
    msgtype: str
    count: int


def _one_line(err: BaseException) -> str:
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
    text = " ".join(lines)
    if len(text) > 200:
        text = text[:197] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _undefined(fielddefs: Mapping[str, Any], msgtype: str) -> str | None:
    """The first type ``msgtype`` needs (itself, else a nested field's, by name) that has no
    definition."""
    if msgtype not in fielddefs:
        return msgtype
    missing = sorted(n for n in used_types(fielddefs, msgtype) if n not in fielddefs)
    return missing[0] if missing else None


def bag_violation(message: str) -> ContractViolation:
    """A BAG-1 ContractViolation."""
    return ContractViolation([Finding("BAG-1", message)])


def _store_name(name: str) -> Any:
    """The rosbags ``Stores`` member called ``name`` (checked without loading it)."""
    from rosbags.typesys import Stores

    try:
        return Stores[name.upper()]
    except KeyError:
        names = ", ".join(s.name.lower() for s in Stores)
        raise ReplayError(f"unknown typestore {name!r} (rosbags knows: {names})") from None


class Bag:
    """An open bag. Use :func:`~marlspec.replay.bagopen.open_bag` (a context manager) to get
    one."""

    def __init__(
        self,
        path: Path,
        reader: Reader | SalvagedReader | FilesReader,
        storage: Storage,
        typestore_name: str,
        types: TypeChoice | None = None,
    ) -> None:
        self.path = path
        self.storage = storage
        self._reader = reader
        self._crc_checked = isinstance(reader, SalvagedReader)  # the scan checked every CRC
        self._qos_differs: set[str] = set()
        topics: dict[str, TopicInfo] = {}
        several: dict[str, set[str]] = {}
        formats: dict[str, set[str]] = {}
        for connection in reader.connections:
            formats.setdefault(connection.topic, set()).add(_serialization(connection))
            known = topics.get(connection.topic)
            if known is None:
                topics[connection.topic] = TopicInfo(
                    connection.topic, connection.msgtype, connection.msgcount
                )
            else:  # a topic's count is of every connection, whatever types they have
                if known.msgtype != connection.msgtype:
                    several.setdefault(connection.topic, {known.msgtype}).add(connection.msgtype)
                topics[connection.topic] = TopicInfo(
                    known.name, known.msgtype, known.count + connection.msgcount
                )
        self.topics: Mapping[str, TopicInfo] = topics
        """Every topic of the bag."""
        self.ambiguous: Mapping[str, frozenset[str]] = {t: frozenset(v) for t, v in several.items()}
        """Topics recorded with more than one message type."""
        self.formats: Mapping[str, frozenset[str]] = {t: frozenset(v) for t, v in formats.items()}
        """The serialization formats each topic's connections declare (rosbag2 writes
        ``cdr``; an mcap channel's message encoding)."""
        self.overridden: dict[str, str] = {}
        """Types whose bag definition differs from the chosen one: type -> where that is from."""
        self.conflicting: dict[str, str] = {}
        """Types the bag defines more than once, differently (BAG-3): type -> how."""
        self.typestore, self.bad_definitions = self._build_typestore(
            typestore_name, types or TypeChoice()
        )

    def _build_typestore(self, name: str, choice: TypeChoice) -> tuple[Typestore, dict[str, str]]:
        """The named typestore, with the bag's own definitions (which win unless ``choice``
        overrides them: BAG-11) and marlspec's."""
        from rosbags.typesys import Stores, get_typestore

        store_name = _store_name(name)
        defined = bag_definitions(self._reader.connections)
        from_bag: dict[str, Any] = dict(defined.types)
        bad = {k: _one_line(v) for k, v in defined.unparsed.items()}
        self.conflicting = defined.conflicting
        for type_name, definition in marlspec_types().items():
            from_bag.setdefault(type_name, definition)
        chosen: dict[str, tuple[Any, str]] = {}
        files = load_msg_files(choice.files)
        if not choice.prefer_typestore and not bad and self._defines_all({**from_bag, **files}):
            # every type the bag's topics use is defined (by the bag or the given files), so
            # the named typestore cannot contribute a definition: do not load it (importing a
            # rosbags store module takes ~0.2 s, most of a small replay's start-up)
            base = get_typestore(Stores.EMPTY)
        else:
            base = get_typestore(store_name)
        if choice.prefer_typestore:
            preferred = f"the {name} typestore (preferred)"
            for k in from_bag:
                if k in base.fielddefs:
                    chosen[k] = (base.fielddefs[k], preferred)
        chosen.update((k, (v, "the given .msg files")) for k, v in files.items())
        for type_name, (definition, source) in chosen.items():
            known = from_bag.get(type_name)
            if known is not None and list(known[1]) != list(definition[1]):
                self.overridden[type_name] = source
            bad.pop(type_name, None)
            from_bag[type_name] = definition
        new = {k: v for k, v in from_bag.items() if k not in base.fielddefs}
        differ = {
            k: v
            for k, v in from_bag.items()
            if k in base.fielddefs and list(base.fielddefs[k][1]) != list(v[1])
        }
        try:
            if differ:  # the bag's (or the chosen) definitions describe its bytes: rebuild
                store = get_typestore(Stores.EMPTY)
                merged = dict(base.fielddefs)
                merged.update(from_bag)
                store.register(merged)
                return store, bad
            if new:
                base.register(new)
        except Exception as err:
            for type_name in {**new, **differ}:
                bad.setdefault(type_name, _one_line(err))
        return base, bad

    def _defines_all(self, fielddefs: Mapping[str, Any]) -> bool:
        """Whether ``fielddefs`` define every type (nested ones included) of every topic."""
        return all(_undefined(fielddefs, c.msgtype) is None for c in self._reader.connections)

    @property
    def reader(self) -> Reader | SalvagedReader | FilesReader:
        """The open rosbags reader (its connections), what was salvaged of a cut bag, or the
        files of a directory without metadata.yaml."""
        return self._reader

    def raw_messages(self, connections: Sequence[Any] = ()) -> Iterable[tuple[Any, int, bytes]]:
        """``(connection, log time, bytes)`` of every message of ``connections`` (all when
        empty) that the storage holds, whatever QoS ``metadata.yaml`` gives (BAG-10)."""
        return storage_messages(self._reader, connections, self._qos_differs)

    @property
    def salvaged(self) -> SalvagedReader | None:
        """What was read of a damaged (cut) mcap bag; ``None`` for an intact bag (one read
        by a scan of its data section too: :mod:`~marlspec.replay.mcapshape`)."""
        reader = self._reader
        return reader if isinstance(reader, SalvagedReader) and reader.damage else None

    def load_findings(self, topics: Iterable[str]) -> list[Finding]:
        """The warnings about how ``topics`` were read (after :meth:`read`): BAG-8 for a cut
        bag (where, and what was lost), BAG-10 for a ``metadata.yaml`` that is missing or
        whose QoS differ from the storage files'."""
        wanted = set(topics)
        found = []
        salvaged = self.salvaged
        if salvaged is not None:
            found.append(Finding("BAG-8", f"the bag is cut short: {salvaged.loss(wanted)}"))
        files: list[Path] = []
        if isinstance(self._reader, FilesReader):
            files = self._reader.files
        elif self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            files = storage_files(self.path)
        if files:
            names = ", ".join(f.name for f in files)
            found.append(
                Finding(
                    "BAG-10",
                    f"{self.path} has no metadata.yaml: replayed its "
                    f"{len(files)} storage file(s) in file order ({names})",
                )
            )
        found += self._override_findings(wanted)
        differ = sorted(self._qos_differs & wanted)
        if differ:
            found.append(
                Finding(
                    "BAG-10",
                    f"metadata.yaml gives other offered QoS than the storage file(s) for "
                    f"{', '.join(differ)}: replayed what the storage holds, as ros2 bag play does",
                )
            )
        return found

    def _override_findings(self, topics: set[str]) -> list[Finding]:
        """BAG-11: the types of ``topics`` whose bag definition was overridden."""
        found = []
        for topic in sorted(topics & set(self.topics)):
            msgtype = self.topics[topic].msgtype
            for type_name in sorted(used_types(self.typestore.fielddefs, msgtype)):
                if type_name in self.overridden:
                    used = "" if type_name == msgtype else f" (used by {msgtype})"
                    found.append(
                        Finding(
                            "BAG-11",
                            f"the bag's definition of {type_name}{used}, topic {topic}, differs "
                            f"from the one in {self.overridden[type_name]}: replayed with that "
                            "one",
                        )
                    )
        return found

    def check_crcs(self) -> None:
        """BAG-1 when an mcap file fails the CRC of its data section or of its summary (rosbags
        checks only the chunks' CRCs), or its summary does not describe its data section
        (rosbags reads the messages through the summary's chunk indexes and channels:
        :mod:`~marlspec.replay.mcapcheck`). A file-compressed bag (``NAME.mcap.zstd``) is
        checked on the files rosbags decompressed when it opened the bag.

        Raises:
            ContractViolation: BAG-1 naming the file that fails, and what disagrees.
        """
        if self._crc_checked or self.storage is not Storage.MCAP:
            return
        self._crc_checked = True
        for file, name in self._mcap_files():
            try:
                error = mcap_error(file, name)
            except OSError as err:
                raise bag_violation(f"reading {file} failed: {_one_line(err)}") from err
            if error is not None:
                raise bag_violation(error)

    def _mcap_files(self) -> list[tuple[Path, str]]:
        """``(path, name to report)`` of each mcap file to check: those rosbags opened for a
        bag directory (for a file-compressed bag, its decompressed copies), else the files of
        the path."""
        directory = getattr(self._reader, "storage", None)
        storages = getattr(directory, "storages", None)
        compressed = getattr(getattr(directory, "metadata", None), "compression_mode", None)
        if not storages:
            return [(f, f.name) for f in mcap_files(self.path)]
        files = [Path(s.path) for s in storages]
        if compressed == "file":  # rosbags names each copy after its file, less ".zstd"
            return [(f, f"{f.name}.zstd (decompressed)") for f in files if f.suffix == ".mcap"]
        return [(f, f.name) for f in files if f.suffix.lower() == ".mcap"]

    def format_findings(self, topics: Iterable[str]) -> list[Finding]:
        """BAG-1 findings for topics whose connections declare a serialization format other
        than CDR: their bytes are not what a CDR decoder reads (rosbag2 keeps such a bag,
        ``wrong_rmw_test``, to check that ``ros2 bag play`` refuses it), and decoded as CDR
        they give numbers that were never sent."""
        found = []
        for topic in topics:
            other = sorted(f for f in self.formats.get(topic, ()) if f != CDR)
            if other:
                named = ", ".join(repr(f) for f in other)
                found.append(
                    Finding(
                        "BAG-1",
                        f"topic {topic} is recorded with serialization format {named}, not "
                        f"{CDR!r}: marlspec decodes CDR only (what rosbag2 writes with the "
                        "default rmw), and ros2 bag play refuses the topic too; convert the "
                        "bag to CDR, or leave the topic out of the mapping",
                    )
                )
        return found

    def require_types(self, topics: Iterable[str]) -> list[Finding]:
        """BAG-3 findings for topics whose message type has no usable definition: none, one
        that does not parse, or two that differ (for it or a type it uses)."""
        found = []
        for topic in topics:
            info = self.topics.get(topic)
            if info is None:
                continue
            used = sorted(used_types(self.typestore.fielddefs, info.msgtype))
            conflict = next((t for t in used if t in self.conflicting), None)
            if conflict is not None:
                found.append(
                    Finding(
                        "BAG-3", f"topic {topic} ({info.msgtype}): {self.conflicting[conflict]}"
                    )
                )
            elif info.msgtype in self.bad_definitions:
                found.append(
                    Finding(
                        "BAG-3",
                        f"the bag's definition of {info.msgtype} (topic {topic}) does not parse: "
                        f"{self.bad_definitions[info.msgtype]}",
                    )
                )
            elif (missing := _undefined(self.typestore.fielddefs, info.msgtype)) is not None:
                what = (
                    info.msgtype
                    if missing == info.msgtype
                    else f"{missing} (used by {info.msgtype})"
                )
                found.append(
                    Finding(
                        "BAG-3",
                        f"topic {topic} needs message type {what}, which neither the bag "
                        "nor the typestore defines; record with definitions (mcap does by "
                        "default) or name a typestore that has it (typestore = ...)",
                    )
                )
            elif (problem := nesting_problem(self.typestore.fielddefs, info.msgtype)) is not None:
                found.append(
                    Finding(
                        "BAG-3", f"topic {topic}: no message of {info.msgtype} decodes: {problem}"
                    )
                )
        return found

    def read(self, topics: Sequence[str]) -> list[Message]:
        """Every message of ``topics``, in replay order (:func:`~.order.chronological`).

        Raises:
            ContractViolation: BAG-1 when rosbags fails, or when the number of messages read on
                a topic is not the number the bag's metadata gives.
        """
        wanted = set(topics)
        connections = [c for c in self._reader.connections if c.topic in wanted]
        if not connections:
            return []
        self.check_crcs()
        try:
            messages = [(t, c.topic, bytes(d)) for c, t, d in self.raw_messages(connections)]
        except Exception as err:  # a corrupt chunk, a truncated file, a bad sqlite page...
            raise bag_violation(f"reading {self.path} failed: {_one_line(err)}") from err
        if self.storage is Storage.SQLITE3:  # sqlite is dynamically typed; mcap stores a u64
            _require_int_times(messages)
        counts: dict[str, int] = dict.fromkeys(wanted, 0)
        for _, topic, _ in messages:
            counts[topic] += 1
        listed = {t: self.topics[t].count for t in wanted if t in self.topics}
        reader = self._reader
        if isinstance(reader, SalvagedReader) and not reader.damage and reader.listed:
            # a complete bag read by a scan of its data: its metadata.yaml's counts
            listed = {t: reader.listed.get(t, 0) for t in listed}
        wrong = [
            f"{topic}: the metadata says {listed[topic]}, the data holds {counts[topic]}"
            for topic in sorted(listed)
            if counts[topic] != listed[topic]
        ]
        if wrong:
            culprit = (
                "an mcap summary (its statistics or chunk indexes) that disagrees with its data "
                "section"
                if self.path.is_file() and self.storage is Storage.MCAP
                else "a metadata.yaml that disagrees with its data file (for example on QoS)"
            )
            raise bag_violation(
                "message counts disagree with the bag's metadata ("
                + "; ".join(wrong)
                + f"): {culprit} hides messages"
            )
        return chronological(messages, self.stamp_readers(wanted))

    def stamp_readers(self, topics: Iterable[str]) -> dict[str, StampReader | None]:
        """How to read each topic's header stamps (``None``: its type has no header)."""
        fielddefs = self.typestore.fielddefs
        decode = self.typestore.deserialize_cdr
        return {
            t: stamp_reader(fielddefs, self.topics[t].msgtype, decode)
            for t in topics
            if t in self.topics and t not in self.ambiguous
        }

    def decode(self, message: Message, msgtype: str) -> Any:
        """The deserialized message.

        Raises:
            ContractViolation: BAG-1 for bytes that do not deserialize as ``msgtype``.
        """
        try:
            return self.typestore.deserialize_cdr(message[2], msgtype)
        except Exception as err:
            raise bag_violation(
                f"the message on {message[1]} at log time {message[0]} ns does not deserialize "
                f"as {msgtype}: {_one_line(err)}"
            ) from err

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._reader.is_open:
            try:
                self._reader.close()
            except Exception:  # closing a half-broken bag: nothing left to report
                return

    def __enter__(self) -> Bag:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _serialization(connection: Any) -> str:
    """The serialization format a connection declares (``cdr`` when it says none: a
    connection of a reader other than rosbag2's)."""
    return str(getattr(connection.ext, "serialization_format", CDR))


def _require_int_times(messages: Sequence[Message]) -> None:
    """BAG-1 for a log time that is not an integer (a sqlite3 row holding TEXT or REAL)."""
    bad = next((m for m in messages if type(m[0]) is not int), None)
    if bad is not None:
        raise bag_violation(
            f"a message on {bad[1]} has the log time {bad[0]!r} ({type(bad[0]).__name__}): "
            "a log time is an integer number of ns; the storage holds a row rosbag2 does not write"
        )
