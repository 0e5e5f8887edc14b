"""Where a message's commit comes from (``ConnectorConfig.commit_source``), and service requests.

- ``stamp``: ``floor(stamp / commit_period)`` of the message's header stamp (the built-in sim
  stamps commit ``k`` with exactly ``k * period``; a Gazebo odometry on sim time maps to the
  control period it falls in);
- ``clock``: the newest ``/clock`` time received before the message, over the period (for
  messages without a stamp);
- ``field``: an integer counter the graph writes into the message (exact, when it does);
- ``arrival``: the number of the robot's messages received since the last reset.

``docs/ros2.md`` ("Commit sources") says what each can and cannot guarantee. Service requests
(``reset_request``, ``pause.request``) are built here too, with each field checked against the
type's own field table, so a wrong name or type fails when the connector is built, not on the
wire.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from operator import attrgetter
from typing import Any

from .commit import CommitCodec
from .config import ConnectorConfig, RequestFields

__all__ = ["ArrivalCounter", "ClockTracker", "build_request", "commit_reader"]

_INTEGER_TYPES = frozenset(
    ("byte", "char", "octet", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64")
) | {"uint64"}
_FLOAT_TYPES = frozenset(("float", "double", "float32", "float64"))


class ClockTracker:
    """The newest time received on the clock topic (``-1``: none yet), in nanoseconds."""

    def __init__(self) -> None:
        self.newest_ns = -1

    def on_clock(self, message: Any) -> None:
        clock = message.clock
        self.newest_ns = clock.sec * 1_000_000_000 + clock.nanosec


class ArrivalCounter:
    """Per-robot message counts, restarted by each reset."""

    def __init__(self) -> None:
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def next(self, robot: str) -> int:
        with self._lock:
            count = self._counts.get(robot, -1) + 1
            self._counts[robot] = count
            return count

    def restart(self) -> None:
        with self._lock:
            self._counts = {}


def commit_reader(
    config: ConnectorConfig,
    codec: CommitCodec,
    robot: str,
    clock: ClockTracker | None,
    counter: ArrivalCounter | None,
) -> Callable[[Any], int]:
    """The function that reads ``robot``'s commit off one observation message."""
    source = config.commit_source
    if source == "field":
        field_of = attrgetter(config.commit_field)
        return lambda message: int(field_of(message))
    if source == "clock" and clock is not None:
        period = codec.period_ns
        return lambda message: clock.newest_ns // period if clock.newest_ns >= 0 else -1
    if source == "arrival" and counter is not None:
        return lambda message: counter.next(robot)
    stamp_of, commit_of = attrgetter(config.observation_fields.stamp), codec.commit

    def from_stamp(message: Any) -> int:
        stamp = stamp_of(message)
        return commit_of(stamp.sec, stamp.nanosec)

    return from_stamp


def _kind_ok(kind: str, value: bool | int | float | str) -> bool:
    base = kind.split("<=", maxsplit=1)[0]
    if base == "boolean":
        return isinstance(value, bool)
    if base in _INTEGER_TYPES:
        return isinstance(value, int) and not isinstance(value, bool)
    if base in _FLOAT_TYPES:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if base in ("string", "wstring"):
        return isinstance(value, str)
    return False


def build_request(service_type: Any, fields: RequestFields, where: str) -> Any:
    """A request of ``service_type`` with ``fields`` set (attribute paths into the request).

    Raises:
        ValueError: for a field the request does not have, or a value of the wrong kind,
            naming the field and what the type offers.
    """
    request = service_type.Request()
    for path, value in fields:
        *parents, leaf = path.split(".")
        target = request
        for part in parents:
            if not hasattr(target, "get_fields_and_field_types"):
                raise ValueError(f"{where}: {path!r} goes into a field that is not a message")
            table = target.get_fields_and_field_types()
            if part not in table:
                raise ValueError(
                    f"{where}: {type(target).__name__} has no field {part!r} (in {path!r}); "
                    f"its fields: {', '.join(sorted(table)) or 'none'}"
                )
            target = getattr(target, part)
        if not hasattr(target, "get_fields_and_field_types"):
            raise ValueError(f"{where}: {path!r} goes into a field that is not a message")
        table = target.get_fields_and_field_types()
        if leaf not in table:
            raise ValueError(
                f"{where}: {type(target).__name__} has no field {leaf!r} (in {path!r}); "
                f"its fields: {', '.join(sorted(table)) or 'none'}"
            )
        kind = table[leaf]
        if not _kind_ok(kind, value):
            raise ValueError(f"{where}: {path} is a {kind}, got {value!r}")
        setattr(
            target, leaf, float(value) if kind.split("<=", maxsplit=1)[0] in _FLOAT_TYPES else value
        )
    return request
