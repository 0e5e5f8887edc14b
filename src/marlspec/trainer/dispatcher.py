"""One dispatcher, one documented order: validators, then agents, then callbacks."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from marlspec.contracts.events import Event, Source
from marlspec.contracts.records import EventRecord

from .hooks import hook_of

__all__ = ["Dispatcher", "ListenerFailed"]


class ListenerFailed(Exception):
    """A listener raised while handling an event (internal: the trainer unwraps it)."""

    def __init__(self, source: Source, listener: object, error: Exception) -> None:
        self.source = source
        self.listener = listener
        self.error = error
        super().__init__(f"{type(listener).__name__} raised {error!r}")


class Dispatcher:
    """Delivers each event to the listeners that handle it, group by group, in order.

    Args:
        groups: ``(source, listeners)`` pairs in delivery order. The trainer passes validators
            (``Source.VALIDATOR``), agents (``Source.AGENT``), then callbacks
            (``Source.CALLBACK``); within a group listeners keep their given order.

    A listener that raises stops delivery of that event to the listeners after it (so a strict
    validator keeps a bad transition away from learning); the trainer reports the exception.
    """

    __slots__ = ("_table",)

    def __init__(self, groups: Sequence[tuple[Source, Sequence[object]]]) -> None:
        table: dict[Event, tuple[tuple[Source, object, Callable[[Any], object]], ...]] = {}
        for event in Event:
            row = []
            for source, listeners in groups:
                for listener in listeners:
                    hook = hook_of(listener, event)
                    if hook is not None:
                        row.append((source, listener, hook))
            table[event] = tuple(row)  # type: ignore[arg-type]
        self._table = table

    def listens(self, event: Event) -> bool:
        """Whether any listener handles ``event``."""
        return bool(self._table[event])

    def dispatch(self, record: EventRecord) -> None:
        """Deliver ``record`` to every listener of ``record.event``.

        Raises:
            ListenerFailed: wrapping the first exception a listener raised.
        """
        for source, listener, hook in self._table[record.event]:
            try:
                hook(record)
            except Exception as err:
                raise ListenerFailed(source, listener, err) from err
