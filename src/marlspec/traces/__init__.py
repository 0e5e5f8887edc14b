"""Event traces: the JSON Lines format, the recorder callback, and the event digest."""

from __future__ import annotations

from .format import TraceRecord, dumps_record, iter_trace, parse_line
from .recorder import EventDigest, TraceRecorder

__all__ = [
    "EventDigest",
    "TraceRecord",
    "TraceRecorder",
    "dumps_record",
    "iter_trace",
    "parse_line",
]
