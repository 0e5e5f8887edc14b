"""One dispatcher, one documented order: guards, then validators, agents, callbacks.

Two kinds of subscriber:

* **Guards** (the transition and space validators) check a record *before* it is emitted. A
  guard that raises (a strict validator's ``ContractViolation``) stops the emission: no listener
  sees the record, and the trainer reports the exception in the record's place, so the bad
  transition never reaches learning and every listener still sees a grammar-valid stream.
* **Listeners** (the event-order validator, then agents, then callbacks) receive every emitted
  event. A listener that raises does not stop delivery to the listeners after it: each listener
  sees the whole stream. The first exception is reported after delivery; later ones are kept.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

from marlspec.contracts.events import Event, Source
from marlspec.contracts.records import EventRecord

from .hooks import hook_of

__all__ = ["Delivery", "Dispatcher", "ListenerFailed"]

_Row = tuple[tuple[Source, object, Callable[[Any], object]], ...]


class ListenerFailed(Exception):
    """A subscriber raised while handling an event (internal: the trainer unwraps it).

    Attributes:
        source: the group of the subscriber that raised first.
        listener: that subscriber.
        error: its exception.
        others: ``(source, exception)`` of listeners that raised later for the same event.
    """

    def __init__(
        self,
        source: Source,
        listener: object,
        error: BaseException,
        others: Sequence[tuple[Source, BaseException]] = (),
    ) -> None:
        self.source = source
        self.listener = listener
        self.error = error
        self.others = tuple(others)
        super().__init__(f"{type(listener).__name__} raised {error!r}")


def _table(groups: Sequence[tuple[Source, Sequence[object]]]) -> dict[Event, _Row]:
    table: dict[Event, _Row] = {}
    for event in Event:
        row = []
        for source, subscribers in groups:
            for subscriber in subscribers:
                hook = hook_of(subscriber, event)
                if hook is not None:
                    row.append((source, subscriber, hook))
        table[event] = tuple(row)  # type: ignore[arg-type]
    return table


class Dispatcher:
    """Checks records with guards, then delivers them to listeners, group by group.

    Args:
        groups: ``(source, listeners)`` pairs in delivery order. The trainer passes the
            event-order validator (``Source.VALIDATOR``), agents (``Source.AGENT``), then
            callbacks (``Source.CALLBACK``); within a group listeners keep their given order.
        guards: validators that check a record before it is emitted (``Source.VALIDATOR``).
    """

    __slots__ = ("_guards", "_table")

    def __init__(
        self,
        groups: Sequence[tuple[Source, Sequence[object]]],
        guards: Sequence[object] = (),
    ) -> None:
        self._table = _table(groups)
        self._guards = _table([(Source.VALIDATOR, guards)])

    def listens(self, event: Event) -> bool:
        """Whether any listener or guard handles ``event``."""
        return bool(self._table[event] or self._guards[event])

    def guards(self, event: Event) -> bool:
        """Whether any guard checks ``event``'s records."""
        return bool(self._guards[event])

    def check(self, record: EventRecord) -> None:
        """Run the guards of ``record.event``; the first that raises stops the check.

        Raises:
            ListenerFailed: wrapping the guard's exception; the record must not be emitted.
        """
        _check(self._guards[record.event], record)

    def dispatch(self, record: EventRecord) -> None:
        """Deliver ``record`` to every listener of ``record.event``, even after one raised.

        Raises:
            ListenerFailed: after delivery, wrapping the first exception a listener raised.
        """
        _deliver(self._table[record.event], record)

    def delivery(self, event: Event) -> Delivery:
        """``dispatch`` for the records of ``event``, resolved once (for the step loop): one
        listener is its hook itself (no frame between), two are unrolled, more go in a loop.
        See :data:`Delivery`."""
        row = self._table[event]
        if len(row) == 1:
            return _alone(row[0])
        if len(row) == 2:
            return _two(*row), _failed
        return functools.partial(_deliver, row), _failed

    def checking(self, event: Event) -> Delivery:
        """``check`` for the records of ``event``, resolved once (for the step loop)."""
        row = self._guards[event]
        return _alone(row[0]) if len(row) == 1 else (functools.partial(_check, row), _failed)


Delivery = tuple[Callable[[Any], object], Callable[[BaseException], ListenerFailed]]
"""``(call, failed)``: ``call(record)`` delivers the record; when it raises ``error``,
``failed(error)`` is the :class:`ListenerFailed` that ``dispatch`` (or ``check``) would have
raised."""


def _alone(entry: tuple[Source, object, Callable[[Any], object]]) -> Delivery:
    """Delivery to one subscriber: its hook, and whatever it raises is that subscriber's."""
    source, listener, hook = entry
    return hook, functools.partial(ListenerFailed, source, listener)


def _failed(error: BaseException) -> ListenerFailed:
    """What a wrapping delivery raised: always a ListenerFailed (anything else, a fault of the
    dispatcher itself, goes on up)."""
    if isinstance(error, ListenerFailed):
        return error
    raise error


def _two(
    first: tuple[Source, object, Callable[[Any], object]],
    second: tuple[Source, object, Callable[[Any], object]],
) -> Callable[[Any], None]:
    """Delivery to two listeners (the event-order validator and one agent, with validation
    on): what ``_deliver`` does for a row of two, unrolled."""
    source, listener, hook = first
    later_source, later_listener, later_hook = second

    def deliver(record: Any) -> None:
        try:
            hook(record)
        except BaseException as err:
            others: list[tuple[Source, BaseException]] = []
            try:
                later_hook(record)
            except BaseException as later:
                others.append((later_source, later))
            raise ListenerFailed(source, listener, err, others) from err
        try:
            later_hook(record)
        except BaseException as err:
            raise ListenerFailed(later_source, later_listener, err) from err

    return deliver


def _check(row: _Row, record: Any) -> None:
    for source, guard, hook in row:
        try:
            hook(record)
        except BaseException as err:
            raise ListenerFailed(source, guard, err) from err


def _deliver(row: _Row, record: Any) -> None:
    first: tuple[Source, object, BaseException] | None = None
    others: list[tuple[Source, BaseException]] | None = None  # made only when needed
    for source, listener, hook in row:
        try:
            hook(record)
        except BaseException as err:
            if first is None:
                first = (source, listener, err)
            elif others is None:
                others = [(source, err)]
            else:
                others.append((source, err))
    if first is not None:
        raise ListenerFailed(*first, others or ()) from first[2]
