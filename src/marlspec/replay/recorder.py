"""BagRecorder: a callback that records a trainer run into a rosbag2 bag, chunk by chunk.

A recording is a **split bag**: every chunk is a complete storage file of its own (mcap by
default, sqlite3 on request), written to a hidden temporary directory, moved into the bag
directory, and only then listed in ``metadata.yaml``, which is replaced atomically. At every
moment the bag directory is therefore a valid rosbag2 bag of the chunks written so far: a run
killed with SIGKILL (or a trainer that fails) leaves a bag that opens and replays up to its last
complete chunk. A chunk ends at every ``on_flush`` (the end of each episode), every
``chunk_steps`` steps, and at ``on_train_end``; the first is written at ``on_train_start``.

Raw middleware topics (what ``ros2 bag record`` would see) can be recorded next to the run's
records through the :class:`RawTopicSink` methods ``add_topic`` and ``write_raw``, which are
thread-safe (a ROS executor thread may call them while the trainer steps).
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from marlspec.contracts.extras import Extras
from marlspec.contracts.records import (
    EpisodeEnd,
    EpisodeStart,
    ExceptionInfo,
    Flush,
    ResetData,
    StepData,
    StepStart,
    TrainEnd,
    TrainStart,
)
from marlspec.spec import SPEC_VERSION
from marlspec.traces.format import dumps_record, event_line
from marlspec.trainer.hooks import Callback
from marlspec.version import __version__

from ._deps import require_rosbags
from .bag import Storage
from .codec import encode, encode_mapping_parts
from .digest import StepDataDigest
from .errors import ReplayError
from .mapping import DEFAULT_NAMESPACE
from .msgs import EVENT_TYPE, RECORD_TYPE, event_cdr, marlspec_types, record_cdr
from .recorded import RECORDING_FORMAT, recording_topics
from .spaces import space_to_value
from .storage import TopicSpec, dump_flow, dump_yaml, write_storage_file

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = ["BagRecorder", "RawTopicSink"]

_EXTENSIONS = {Storage.MCAP: "mcap", Storage.SQLITE3: "db3"}
_STEP_RECORD = (
    "agents",
    "actions",
    "rewards",
    "terminations",
    "truncations",
    "infos",
    "next_observations",
    "next_agents",
    "next_state",
)
"""The StepData fields a step record holds (the observations and state of a step are the
previous step's next ones, or the reset's)."""
_KEYS = {name: encode(name) for name in (*_STEP_RECORD, "extras")}


def extras_value(extras: Extras) -> dict[str, dict[str, Any]]:
    """Typed extras as plain values: ``{"module.QualifiedName": {field: value}}``."""
    out: dict[str, dict[str, Any]] = {}
    for payload in extras:
        if not dataclasses.is_dataclass(payload) or isinstance(payload, type):
            continue  # Extras admits only dataclass instances; kept for the type checker
        kind = type(payload)
        out[f"{kind.__module__}.{kind.__qualname__}"] = {
            f.name: getattr(payload, f.name) for f in dataclasses.fields(payload)
        }
    return out


class RawTopicSink(Protocol):
    """Where an env (the ROS 2 connector) hands the raw messages it sends and receives."""

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        msgdef: str | None = None,
        rihs01: str | None = None,
        qos: Sequence[Any] = (),
    ) -> None:
        """Declare a topic before its first message (definition from the typestore if None).

        ``qos`` holds the offered QoS profiles, each a rosbags ``Qos`` or a mapping with
        ``reliability`` (``reliable``/``best_effort``), ``durability``
        (``volatile``/``transient_local``) and ``depth``; the bag's metadata lists them as
        ``ros2 bag record`` does.
        """
        ...

    def write_raw(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Record one serialized (CDR) message with its receive time."""
        ...

    def now(self) -> int:
        """The recorder's clock in ns (use it for ``log_time_ns`` to interleave correctly)."""
        ...


def _qos(item: Any, topic: str) -> Any:
    """A rosbags ``Qos`` from a ``Qos`` or a ``{reliability, durability, depth}`` mapping."""
    if not isinstance(item, Mapping):
        return item
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    try:
        reliability = QosReliability[str(item.get("reliability", "reliable")).upper()]
        durability = QosDurability[str(item.get("durability", "volatile")).upper()]
        depth = int(item.get("depth", 10))
    except (KeyError, TypeError, ValueError) as err:
        raise ReplayError(f"topic {topic}: unknown QoS {dict(item)!r}") from err
    zero = QosTime(0, 0)
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        reliability,
        durability,
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )


def _event_line(data: Any) -> str:
    extra: dict[str, Any] = {}
    if isinstance(data, ExceptionInfo):
        extra = {
            "phase": data.phase.value,
            "source": data.source.value,
            "error": type(data.error).__name__,
            "message": str(data.error)[:500],
            "recoverable": data.recoverable,
        }
    elif isinstance(data, EpisodeEnd):
        extra = {"reason": data.reason.value, "steps": data.steps}
    elif isinstance(data, TrainEnd):
        extra = {"status": data.status.value}
    if not extra:
        return event_line(data.event.value, data.episode, data.step)
    return dumps_record(data.event.value, data.episode, data.step, **extra)


class BagRecorder(Callback):
    """Records a run (events, resets, steps) into a rosbag2 bag at ``path``.

    Args:
        path: the bag directory to create (it must not exist).
        storage: ``"mcap"`` (default) or ``"sqlite3"``.
        chunk_steps: end a chunk after this many steps even inside an episode.
        namespace: the topic prefix of the run's records.
        clock: log time source in ns (default ``time.time_ns``); own records get strictly
            increasing stamps from it.

    Raises:
        ReplayError: ``path`` exists, or rosbags is not installed.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: Storage | str = Storage.MCAP,
        chunk_steps: int = 256,
        namespace: str = DEFAULT_NAMESPACE,
        clock: Callable[[], int] | None = None,
    ) -> None:
        require_rosbags()
        if not isinstance(chunk_steps, int) or chunk_steps < 1:
            raise ValueError(f"chunk_steps must be a positive int, got {chunk_steps!r}")
        self.path = Path(path)
        if self.path.exists():
            raise ReplayError(f"{self.path} exists; a recording needs a new bag directory")
        try:
            self.storage = Storage(storage)
        except ValueError:
            raise ReplayError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}") from None
        self.chunk_steps = chunk_steps
        self.namespace = namespace.rstrip("/") or DEFAULT_NAMESPACE
        self._clock = clock or time.time_ns
        self._lock = threading.Lock()
        self._pending: list[tuple[str, int, bytes]] = []
        self._last_stamp = -1
        self._typestore = self._make_typestore()
        self._topics: dict[str, TopicSpec] = {}
        self._kinds = recording_topics(self.namespace)
        for kind, topic in self._kinds.items():
            self._declare(topic, EVENT_TYPE if kind == "events" else RECORD_TYPE)
        self._digest = StepDataDigest()
        self._steps_in_chunk = 0
        self._started = False
        self._finished = False
        self._meta: dict[str, Any] | None = None
        self._end = 0
        self.chunks = 0
        """Chunks written so far (each is one storage file of the bag)."""
        self.steps = 0
        """Transitions recorded so far."""
        self.dropped = 0
        """Raw messages that arrived after the run ended, not recorded."""

    # -- topics ------------------------------------------------------------------------------

    @staticmethod
    def _make_typestore() -> Typestore:
        from rosbags.typesys import Stores, get_typestore

        store = get_typestore(Stores.ROS2_JAZZY)
        store.register(marlspec_types())
        return store

    def _declare(
        self,
        topic: str,
        msgtype: str,
        msgdef: str | None = None,
        rihs01: str | None = None,
        qos: Sequence[Any] = (),
    ) -> None:
        if msgdef is None or rihs01 is None:
            if msgtype not in self._typestore.fielddefs:
                raise ReplayError(
                    f"no definition of {msgtype} for topic {topic}: pass msgdef and rihs01"
                )
            msgdef = msgdef or self._typestore.generate_msgdef(msgtype, ros_version=2)[0]
            rihs01 = rihs01 or self._typestore.hash_rihs01(msgtype)
        from rosbags.rosbag2.metadata import dump_qos_v9

        qos = [_qos(item, topic) for item in qos]
        qos_metadata = [dict(q) for q in dump_qos_v9(list(qos))]
        qos_text = dump_flow(qos_metadata)
        self._topics[topic] = TopicSpec(msgtype, msgdef, rihs01, tuple(qos), qos_text, qos_metadata)

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        msgdef: str | None = None,
        rihs01: str | None = None,
        qos: Sequence[Any] = (),
    ) -> None:
        """Declare a raw topic (see :class:`RawTopicSink`); re-declaring the same is a no-op."""
        with self._lock:
            known = self._topics.get(topic)
            if known is not None:
                if known.msgtype != msgtype:
                    raise ReplayError(f"topic {topic} is already recorded as {known.msgtype}")
                return
            self._declare(topic, msgtype, msgdef, rihs01, qos)

    def write_raw(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Record one raw message (see :class:`RawTopicSink`)."""
        with self._lock:
            if topic not in self._topics:
                raise ReplayError(f"write_raw on {topic} before add_topic")
            if self._finished:
                self.dropped += 1
                return
            self._pending.append((topic, int(log_time_ns), bytes(data)))

    def now(self) -> int:
        """The recorder's clock (ns), strictly increasing across every record and raw message
        (so the messages of one topic replay in the order they were handed over)."""
        with self._lock:
            return self._stamp()

    # -- records -----------------------------------------------------------------------------

    def _stamp(self) -> int:
        stamp = max(int(self._clock()), self._last_stamp + 1)
        self._last_stamp = stamp
        return stamp

    def _add(self, kind: str, episode: int | None, step: int | None, value: Any) -> None:
        data = record_cdr(kind, episode, step, encode(value))
        with self._lock:
            self._pending.append((self._kinds[kind], self._stamp(), data))

    def _event(self, data: Any) -> None:
        line = event_cdr(_event_line(data))
        with self._lock:
            self._pending.append((self._kinds["events"], self._stamp(), line))

    def on_train_start(self, data: TrainStart) -> None:
        if self._started:
            raise ReplayError("a BagRecorder records one run; give each run its own recorder")
        self._started = True
        self.path.mkdir(parents=True)
        spec = data.env
        self._add(
            "run",
            None,
            None,
            {
                "format": RECORDING_FORMAT,
                "marlspec_version": __version__,
                "spec_version": SPEC_VERSION,
                "kind": spec.kind,
                "possible_agents": tuple(spec.possible_agents),
                "observation_spaces": {
                    a: space_to_value(spec.observation_spaces[a]) for a in spec.possible_agents
                },
                "action_spaces": {
                    a: space_to_value(spec.action_spaces[a]) for a in spec.possible_agents
                },
                "has_state": spec.has_state,
                "state_space": None
                if spec.state_space is None
                else space_to_value(spec.state_space),
                "episodes": data.episodes,
                "seed": data.seed,
            },
        )
        self._event(data)
        self._write_chunk()

    def on_episode_start(self, data: EpisodeStart) -> None:
        self._event(data)

    def on_reset(self, data: ResetData) -> None:
        self._event(data)
        self._add(
            "reset",
            data.episode,
            None,
            {
                "agents": data.agents,
                "active": data.active,
                "observations": data.observations,
                "infos": data.infos,
                "state": data.state,
                "extras": extras_value(data.extras),
            },
        )

    def before_step(self, data: StepStart) -> None:
        self._event(data)

    def after_step(self, data: StepData) -> None:
        self._event(data)
        self._digest.update(data)
        parts = self._digest.parts  # each field encoded once, for the digest and the record
        entries = [(_KEYS[name], parts[name]) for name in _STEP_RECORD]
        entries.append((_KEYS["extras"], encode(extras_value(data.extras))))
        payload = encode_mapping_parts(entries)
        record = record_cdr("step", data.episode, data.step, payload)
        with self._lock:
            self._pending.append((self._kinds["step"], self._stamp(), record))
        self.steps += 1
        self._steps_in_chunk += 1
        if self._steps_in_chunk >= self.chunk_steps:
            self._write_chunk()

    def on_episode_end(self, data: EpisodeEnd) -> None:
        self._event(data)

    def on_exception(self, data: ExceptionInfo) -> None:
        self._event(data)

    def on_flush(self, data: Flush) -> None:
        self._event(data)
        self._write_chunk()

    def on_train_end(self, data: TrainEnd) -> None:
        self._event(data)
        try:
            self._write_chunk()
        finally:
            with self._lock:
                self._finished = True

    # -- chunks ------------------------------------------------------------------------------

    def _write_chunk(self) -> None:
        """Write the pending messages as the next storage file, then list it in the metadata."""
        if not self._started:
            return
        self._add("checkpoint", None, None, {"steps": self.steps, "digest": self._digest.hexdigest})
        with self._lock:
            messages, self._pending = self._pending, []
            topics = dict(self._topics)
        self._steps_in_chunk = 0
        index = self.chunks
        name = f"{self.path.name}_{index}.{_EXTENSIONS[self.storage]}"
        try:
            info = write_storage_file(self.path, name, self.storage, topics, messages)
        except BaseException:  # nothing reached the bag: the next chunk takes these messages
            with self._lock:
                self._pending[:0] = messages
            raise
        self._merge(info, name)
        self.chunks += 1  # the file is in the bag; the next metadata write lists it if this fails
        temporary = self.path / ".metadata.yaml.tmp"
        temporary.write_text(dump_yaml({"rosbag2_bagfile_information": self._meta}) + "\n", "utf-8")
        os.replace(temporary, self.path / "metadata.yaml")

    def _merge(self, info: dict[str, Any], name: str) -> None:
        start = int(info["starting_time"]["nanoseconds_since_epoch"])
        duration = int(info["duration"]["nanoseconds"])
        count = int(info["message_count"])
        if self._meta is None:
            self._meta = {
                **info,
                "relative_file_paths": [],
                "files": [],
                "message_count": 0,
                "topics_with_message_count": [],
                "custom_data": {
                    "marlspec.recording": str(RECORDING_FORMAT),
                    "marlspec.namespace": self.namespace,
                    "marlspec.version": __version__,
                },
            }
            self._end = start + duration
        meta = self._meta
        meta["relative_file_paths"].append(name)
        meta["files"].append(info["files"][0])
        begin = min(int(meta["starting_time"]["nanoseconds_since_epoch"]), start)
        self._end = max(self._end, start + duration)
        meta["starting_time"] = {"nanoseconds_since_epoch": begin}
        meta["duration"] = {"nanoseconds": self._end - begin}
        meta["message_count"] = int(meta["message_count"]) + count
        by_name = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
        for topic in info["topics_with_message_count"]:
            known = by_name.get(topic["topic_metadata"]["name"])
            if known is None:
                meta["topics_with_message_count"].append(dict(topic))
            else:
                known["message_count"] = int(known["message_count"]) + int(topic["message_count"])
