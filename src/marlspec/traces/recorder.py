"""TraceRecorder: a callback that writes the JSON Lines trace, and the event digest."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import IO, Any

from marlspec.checks.findings import brief
from marlspec.contracts.needs import Needs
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
from marlspec.trainer.hooks import Callback

from .format import dumps_record, event_line

__all__ = ["EventDigest", "TraceRecorder"]

_Record = (
    TrainStart
    | EpisodeStart
    | ResetData
    | StepStart
    | StepData
    | EpisodeEnd
    | Flush
    | TrainEnd
    | ExceptionInfo
)


def _extra(data: _Record) -> dict[str, Any]:
    if isinstance(data, ExceptionInfo):
        return {
            "phase": data.phase.value,
            "source": data.source.value,
            "error": type(data.error).__name__,
            "recoverable": data.recoverable,
        }
    if isinstance(data, EpisodeEnd):
        return {"reason": data.reason.value, "steps": data.steps}
    if isinstance(data, TrainEnd):
        return {"status": data.status.value}
    return {}


class TraceRecorder(Callback):
    """Writes one JSON line per event to ``path`` (or an open text stream).

    The file is flushed after every episode and at the end of the run, so a run that dies
    leaves a trace that shows how far it got. Extra keys (``phase``, ``reason``...) are written
    for the reader's benefit and ignored by ``marlspec check-trace``.
    """

    reads = Needs.NONE  # the event, its indices and a few always-captured fields

    def __init__(self, path: str | Path | IO[str]) -> None:
        self._path: Path | None = None
        self._out: IO[str] | None = None
        if isinstance(path, str | Path):
            self._path = Path(path)
        else:
            self._out = path
        self._own = self._path is not None

    def _write(self, data: _Record) -> None:
        if self._out is None:
            if self._path is None:  # pragma: no cover - a stream was given and closed by its owner
                raise ValueError("the trace stream is closed")
            self._out = self._path.open("w", encoding="utf-8")
        extra = _extra(data)
        self._out.write(
            dumps_record(data.event.value, data.episode, data.step, **extra)
            if extra
            else event_line(data.event.value, data.episode, data.step)
        )
        self._out.write("\n")

    on_train_start = _write
    on_episode_start = _write
    on_reset = _write
    before_step = _write
    after_step = _write
    on_episode_end = _write
    on_exception = _write

    def on_flush(self, data: Flush) -> None:
        self._write(data)
        if self._out is not None:
            self._out.flush()

    def on_train_end(self, data: TrainEnd) -> None:
        self._write(data)
        if self._out is not None:
            self._out.flush()
            if self._own:
                self._out.close()
                self._out = None


def _reward_key(reward: Any) -> object:
    """A reward as the digest hashes it: the float it equals exactly (what every reward that a
    float holds has always been hashed as, an int 1 as 1.0), else an exact text of it, so two
    rewards a float cannot tell apart (ints past 2**53) hash apart and an int past a float's
    range (10**400) does not stop the digest with OverflowError."""
    try:
        as_float = float(reward)
        exact = bool(as_float == reward)
    except Exception:  # no float (10**400), or a value whose float() or == raises
        exact = False
    if exact:
        return as_float
    if isinstance(reward, int):
        return ("int", hex(reward))  # hex: no 4,300-digit limit
    return (type(reward).__name__, brief(reward, 200))


class EventDigest(Callback):
    """SHA-256 over the canonical ``(event, episode, step)`` lines of a run.

    Two runs with the same seed must give the same :attr:`hexdigest` (the trainer's event order
    is deterministic). Pass ``data=True`` to also hash rewards, terminations and truncations of
    every step, which makes the digest sensitive to the env's behaviour too.
    """

    reads = Needs.NONE  # indices, rewards and flags: always captured

    def __init__(self, *, data: bool = False) -> None:
        self._hash = hashlib.sha256()
        self._data = data

    @property
    def hexdigest(self) -> str:
        """The digest so far."""
        return self._hash.hexdigest()

    def _feed(self, data: _Record) -> None:
        self._hash.update(event_line(data.event.value, data.episode, data.step).encode())

    on_episode_start = _feed
    on_reset = _feed
    before_step = _feed
    on_episode_end = _feed
    on_flush = _feed
    on_train_end = _feed
    on_exception = _feed

    def on_train_start(self, data: TrainStart) -> None:
        self._hash = hashlib.sha256()
        self._feed(data)

    def after_step(self, data: StepData) -> None:
        self._feed(data)
        if self._data:
            for agent in data.agents:
                self._hash.update(
                    repr(
                        (
                            agent,
                            _reward_key(data.rewards[agent]),
                            bool(data.terminations[agent]),
                            bool(data.truncations[agent]),
                        )
                    ).encode()
                )
