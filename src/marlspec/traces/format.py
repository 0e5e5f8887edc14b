"""The trace file format (fixed by DESIGN.md): JSON Lines, one object per event.

``{"event": "before_step", "episode": 0, "step": 3}``: ``episode`` and ``step`` are integers or
``null``; extra keys are allowed and ignored by the order checker. Parsing happens once, here, at
the untrusted edge: a line that is not a JSON object, or has fields of the wrong type, raises
:class:`~marlspec.errors.TraceFormatError` with its line number. An unknown event *name* is not
a format error but an EV-1 finding, so it is kept as a string.

A file is read one line at a time, never whole, and hostile lines are refused as format errors
with their line number: a line longer than :data:`MAX_LINE_BYTES` (or endless, such as
``/dev/zero``), JSON nested too deeply to parse, an integer with more digits than Python converts.
Two things Python's ``json`` accepts are refused too, since they let a line say something other
than what a reader sees: a key given twice in one object (``{"event": "bogus", "event":
"before_step"}``: ``json`` keeps the last, another parser the first) and ``NaN``/``Infinity``
(not JSON, RFC 8259).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, AnyStr, TypedDict

from marlspec.errors import TraceFormatError

__all__ = [
    "MAX_LINE_BYTES",
    "TraceLine",
    "TraceRecord",
    "dumps_record",
    "event_line",
    "iter_trace",
    "parse_line",
]

MAX_LINE_BYTES = 1 << 20
"""The longest trace line read (1 MiB, newline excluded); a record is a few dozen bytes."""


class TraceLine(TypedDict, total=False):
    """A trace line as it stands in the file (the untrusted shape)."""

    event: str
    episode: int | None
    step: int | None


@dataclass(frozen=True, slots=True)
class TraceRecord:
    """One parsed trace line.

    Attributes:
        event: the event name (checked against the vocabulary by the order checker).
        episode: episode index or ``None``.
        step: step index or ``None``.
        line: 1-based line number in the file.
    """

    event: str
    episode: int | None
    step: int | None
    line: int


class _DuplicateKey(Exception):
    """A key given twice in one JSON object of a line."""


class _NotJson(Exception):
    """``NaN``, ``Infinity`` or ``-Infinity``: Python's extension, not JSON."""


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return obj


def _no_constant(name: str) -> Any:
    raise _NotJson(name)


def _finite(text: str) -> float:
    """A JSON number as a float; one too large for a float (``1e999999``) would read as an
    infinity, which the constants' rule refuses: refused too."""
    value = float(text)
    if math.isinf(value):
        raise _NotJson(f"{text[:40]} (beyond a float's range)")
    return value


_DECODER = json.JSONDecoder(
    object_pairs_hook=_no_duplicates, parse_constant=_no_constant, parse_float=_finite
)
"""Built once (``json.loads`` with hooks builds a decoder per call). With the pairs hook a million
trace lines decode in about the time plain ``json.loads`` takes (1.29 s against 1.24 s, measured);
``parse_constant`` is called only for ``NaN`` and the infinities, ``parse_float`` only for numbers
with a fraction or an exponent (the grammar's keys hold none)."""


def _index(obj: dict[str, Any], key: str, line: int) -> int | None:
    if key not in obj:
        raise TraceFormatError(line, f"missing {key!r} (an integer or null)")
    value = obj[key]
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise TraceFormatError(line, f"{key!r} must be an integer or null, got {json.dumps(value)}")
    if value < 0:
        raise TraceFormatError(line, f"{key!r} must not be negative, got {value}")
    return value


def parse_line(text: str, line: int) -> TraceRecord:
    """Parse one line of a trace file.

    Raises:
        TraceFormatError: the line is not a JSON object with a string ``event`` and integer or
            null ``episode`` and ``step``.
    """
    try:
        obj = _DECODER.decode(text)
    except _DuplicateKey as err:
        raise TraceFormatError(
            line, f"key {json.dumps(err.args[0])} appears twice in one object"
        ) from None
    except _NotJson as err:
        raise TraceFormatError(
            line, f"{err.args[0]} is not JSON (write null, or the value as a string)"
        ) from None
    except json.JSONDecodeError as err:
        raise TraceFormatError(line, f"not valid JSON ({err.msg} at column {err.colno})") from None
    except RecursionError:
        raise TraceFormatError(line, "JSON nested too deeply to be a trace record") from None
    except ValueError as err:  # e.g. an integer beyond sys.get_int_max_str_digits()
        reason = str(err).split(":", 1)[0]
        raise TraceFormatError(line, f"not a readable JSON value ({reason})") from None
    if not isinstance(obj, dict):
        raise TraceFormatError(line, f"each line must be a JSON object, got {type(obj).__name__}")
    event = obj.get("event")
    if not isinstance(event, str):
        what = "missing" if "event" not in obj else f"got {json.dumps(event)}"
        raise TraceFormatError(line, f"'event' must be a string ({what})")
    return TraceRecord(event, _index(obj, "episode", line), _index(obj, "step", line), line)


def iter_trace(source: str | Path | IO[str]) -> Iterator[TraceRecord]:
    """Parse a trace file (path or open text file) line by line; blank lines are skipped.

    Raises:
        TraceFormatError: at the first malformed line (also for bytes that are not UTF-8, and
            for a line longer than :data:`MAX_LINE_BYTES`).
        OSError: when the file cannot be opened.
    """
    if isinstance(source, str | Path):
        with Path(source).open("rb") as handle:
            for number, raw in _bounded_lines(handle.readline):
                try:
                    # a byte order mark opening the file (Windows tools write one) is no text
                    text = raw.decode("utf-8-sig" if number == 1 else "utf-8")
                except UnicodeDecodeError as err:
                    raise TraceFormatError(number, f"not UTF-8 text ({err.reason})") from None
                if text.strip():
                    yield parse_line(text, number)
        return
    number = 0
    try:
        for number, line in _bounded_lines(source.readline):
            text = line.removeprefix("\ufeff") if number == 1 else line  # a byte order mark
            if text.strip():
                yield parse_line(text, number)
    except UnicodeDecodeError as err:  # a text stream decodes ahead: the line is approximate
        raise TraceFormatError(number + 1, f"not UTF-8 text ({err.reason})") from None


def _bounded_lines(readline: Callable[[int], AnyStr]) -> Iterator[tuple[int, AnyStr]]:
    """``(number, line)`` pairs, refusing a line longer than :data:`MAX_LINE_BYTES`.

    For a text stream the bound counts characters.
    """
    number = 0
    while True:
        raw = readline(MAX_LINE_BYTES + 1)
        if not raw:
            return
        number += 1
        if len(raw) > MAX_LINE_BYTES and raw[-1:] not in ("\n", b"\n"):
            raise TraceFormatError(
                number,
                f"line longer than {MAX_LINE_BYTES // (1 << 20)} MiB (one line is one event; "
                "is this a trace file?)",
            )
        yield number, raw


def dumps_record(event: str, episode: int | None, step: int | None, **extra: Any) -> str:
    """One trace line (without the newline), keys in the canonical order."""
    return json.dumps(
        {"event": event, "episode": episode, "step": step, **extra}, separators=(",", ":")
    )


_PLAIN = frozenset("abcdefghijklmnopqrstuvwxyz_")


def _json_index(value: int | None) -> str | None:
    if value is None:
        return "null"
    if type(value) is int:
        return str(value)  # what json.dumps writes for an exact int
    return None


def event_line(event: str, episode: int | None, step: int | None) -> str:
    """``dumps_record(event, episode, step)``, the same characters, built without ``json`` for
    the lines of nearly every event (a lower-case event name, int or None indices)."""
    ep, st = _json_index(episode), _json_index(step)
    if ep is None or st is None or not event or not _PLAIN.issuperset(event):
        return dumps_record(event, episode, step)
    return f'{{"event":"{event}","episode":{ep},"step":{st}}}'
