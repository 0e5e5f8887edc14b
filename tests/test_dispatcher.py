"""The step loop's resolved deliveries (``Dispatcher.delivery``: one listener's hook itself, two
unrolled, more in a loop, each with the function that turns what it raised into a
``ListenerFailed``) do exactly what ``Dispatcher.dispatch`` does: every listener is called once,
in order, and the failure after delivery names the first listener that raised, with the later
ones' exceptions, whatever raises. ``Dispatcher.checking`` does what ``check`` does."""

from __future__ import annotations

import functools
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marlspec.contracts.events import Event, Source
from marlspec.contracts.records import Flush
from marlspec.trainer.dispatcher import Dispatcher, ListenerFailed

_ERRORS = {"ok": None, "value": ValueError, "interrupt": KeyboardInterrupt, "exit": SystemExit}


class Listener:
    def __init__(self, name: str, raises: type[BaseException] | None, log: list[str]) -> None:
        self.name, self.raises, self.log = name, raises, log

    def on_flush(self, data: Any) -> None:
        self.log.append(self.name)
        if self.raises is not None:
            raise self.raises(self.name)


def _outcome(deliver: Any, record: Any) -> Any:
    """What a delivery raised: ``dispatch`` itself, or a resolved ``(call, failed)`` pair."""
    if isinstance(deliver, tuple):
        call, failing = deliver
        try:
            call(record)
        except BaseException as error:
            return _outcome(functools.partial(_reraise, failing(error)), record)
        return None
    try:
        deliver(record)
    except ListenerFailed as failed:
        return (
            failed.source,
            getattr(failed.listener, "name", None),
            type(failed.error),
            str(failed.error),
            [(source, type(e), str(e)) for source, e in failed.others],
        )
    return None


def _reraise(failed: ListenerFailed, record: Any) -> None:
    raise failed


@settings(max_examples=200, deadline=None)
@given(
    behaviours=st.lists(
        st.tuples(st.sampled_from(list(Source)), st.sampled_from(list(_ERRORS))),
        min_size=1,
        max_size=4,
    )
)
def test_a_resolved_delivery_does_what_dispatch_does(behaviours: list[tuple[Source, str]]) -> None:
    runs = []
    for resolved in (True, False):
        log: list[str] = []
        groups: dict[Source, list[Listener]] = {}
        for index, (source, kind) in enumerate(behaviours):
            groups.setdefault(source, []).append(Listener(f"l{index}", _ERRORS[kind], log))
        dispatcher = Dispatcher(list(groups.items()))
        record = Flush(0)
        deliver = dispatcher.delivery(Event.FLUSH) if resolved else dispatcher.dispatch
        runs.append((_outcome(deliver, record), log))
    assert runs[0] == runs[1]
    (outcome, log) = runs[0]
    assert sorted(log) == sorted(f"l{i}" for i in range(len(behaviours)))  # each called once
    assert (outcome is None) == all(kind == "ok" for _, kind in behaviours)


@pytest.mark.parametrize("count", [1, 2, 3])
def test_a_resolved_delivery_reports_the_first_listener_that_raised(count: int) -> None:
    log: list[str] = []
    listeners = [Listener(f"l{i}", ValueError if i else None, log) for i in range(count)]
    deliver = Dispatcher([(Source.AGENT, listeners)]).delivery(Event.FLUSH)
    outcome = _outcome(deliver, Flush(0))
    assert log == [f"l{i}" for i in range(count)]
    if count == 1:
        assert outcome is None
    else:
        assert outcome[:3] == (Source.AGENT, "l1", ValueError)
        assert outcome[4] == [(Source.AGENT, ValueError, f"l{i}") for i in range(2, count)]


@settings(max_examples=100, deadline=None)
@given(kinds=st.lists(st.sampled_from(list(_ERRORS)), min_size=1, max_size=3))
def test_a_resolved_check_does_what_check_does(kinds: list[str]) -> None:
    """Guards: the first that raises stops the check, and is the one named."""
    runs = []
    for resolved in (True, False):
        log: list[str] = []
        guards = [Listener(f"g{i}", _ERRORS[kind], log) for i, kind in enumerate(kinds)]
        dispatcher = Dispatcher([], guards)
        check = dispatcher.checking(Event.FLUSH) if resolved else dispatcher.check
        runs.append((_outcome(check, Flush(0)), log))
    assert runs[0] == runs[1]
    outcome, log = runs[0]
    first = next((i for i, kind in enumerate(kinds) if kind != "ok"), None)
    assert log == [f"g{i}" for i in range(len(kinds) if first is None else first + 1)]
    assert (outcome is None) == (first is None)


def test_a_fault_of_a_wrapping_delivery_itself_goes_on_up() -> None:
    """Only a ListenerFailed is a listener's failure; anything else a wrapping delivery raises
    (a fault in the dispatcher) is not turned into one."""
    log: list[str] = []
    listeners = [Listener(f"l{i}", None, log) for i in range(3)]
    _, failed = Dispatcher([(Source.AGENT, listeners)]).delivery(Event.FLUSH)
    with pytest.raises(RuntimeError, match="dispatcher"):
        failed(RuntimeError("a fault in the dispatcher"))
