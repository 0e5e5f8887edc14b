"""The event-order automaton: compiled from the grammar, with the index rules."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marlspec.checks import EventOrderChecker, compile_grammar
from marlspec.contracts import Event, Scope

RUN = [
    ("on_train_start", None, None),
    ("on_episode_start", 0, None),
    ("on_reset", 0, None),
    ("before_step", 0, 0),
    ("after_step", 0, 0),
    ("before_step", 0, 1),
    ("on_exception", 0, 1),
    ("on_episode_end", 0, None),
    ("on_flush", 0, None),
    ("on_episode_start", 1, None),
    ("on_exception", 1, None),
    ("on_episode_end", 1, None),
    ("on_flush", 1, None),
    ("on_exception", None, None),
    ("on_train_end", None, None),
]


def clauses(events):
    checker = EventOrderChecker()
    found = []
    for event in events:
        found += checker.feed(*event)
    found += checker.finish()
    return [f.clause for f in found]


def test_a_run_using_every_production_passes():
    assert clauses(RUN) == []


def test_the_automaton_knows_the_scope_of_each_on_exception():
    auto = compile_grammar()
    scopes = {
        scope for (state, event), (_, scope) in auto.transitions.items() if event is Event.EXCEPTION
    }
    assert scopes == {Scope.RUN, Scope.EPISODE, Scope.STEP}


@pytest.mark.parametrize(
    ("events", "expected"),
    [
        ([("on_train_start", None, None), ("on_frobnicate", None, None)], "EV-1"),
        ([("on_train_start", None, None), ("after_step", 0, 0)], "EV-2"),
        (RUN[:-1], "EV-3"),
        ([*RUN, ("on_train_start", None, None)], "EV-3"),
        ([], "EV-3"),
        ([RUN[0], ("on_episode_start", 1, None), *RUN[2:]], "EV-4"),
        ([*RUN[:4], ("after_step", 1, 0), *RUN[5:]], "EV-4"),
        ([*RUN[:3], ("before_step", 0, 1), ("after_step", 0, 1), *RUN[5:]], "EV-5"),
        ([*RUN[:4], ("after_step", 0, 3), *RUN[5:]], "EV-5"),
        ([("on_train_start", 0, None), *RUN[1:]], "EV-6"),
        ([*RUN[:2], ("on_reset", 0, 0), *RUN[3:]], "EV-6"),
    ],
)
def test_each_ev_clause_has_a_known_bad_sequence(events, expected):
    assert clauses(events)[:1] == [expected]


def test_one_wrong_index_gives_one_finding_not_a_cascade():
    events = [
        *RUN[:3],
        ("before_step", 0, 5),
        ("after_step", 0, 5),
        ("before_step", 0, 6),
        ("on_exception", 0, 6),
        *RUN[7:],
    ]
    assert clauses(events) == ["EV-5"]


def test_after_an_order_violation_the_checker_stays_silent():
    events = [RUN[0], ("after_step", 0, 0), ("after_step", 0, 0), ("bogus", None, None)]
    assert clauses(events) == ["EV-2"]


def test_an_order_finding_names_what_was_expected():
    checker = EventOrderChecker()
    checker.feed("on_train_start", None, None)
    (finding,) = checker.feed("on_reset", 0, None)
    assert "expected on_episode_start or on_train_end or on_exception" in finding.message


_EVENTS = [e.value for e in Event]
_INDICES = [None, 0, 1, 2, 3, True, 1.0, "1"]


def _steady_run(episodes: int, steps: int) -> list[tuple[str, object, object]]:
    run: list[tuple[str, object, object]] = [("on_train_start", None, None)]
    for episode in range(episodes):
        run += [("on_episode_start", episode, None), ("on_reset", episode, None)]
        for step in range(steps):
            run += [("before_step", episode, step), ("after_step", episode, step)]
        run += [("on_episode_end", episode, None), ("on_flush", episode, None)]
    return [*run, ("on_train_end", None, None)]


@settings(max_examples=300, deadline=None)
@given(
    base=st.tuples(st.integers(0, 3), st.integers(0, 4)),
    edits=st.lists(
        st.tuples(
            st.sampled_from(["drop", "repeat", "event", "episode", "step"]),
            st.integers(0, 60),
            st.sampled_from(_EVENTS),
            st.sampled_from(_INDICES),
        ),
        max_size=4,
    ),
)
def test_the_steady_step_path_reports_what_feeding_every_event_reports(base, edits):
    """``before_step``/``after_step`` (the validator's fast path, falling back to ``feed``)
    leave the checker as ``feed`` leaves it and report the same findings, on valid runs and on
    runs with dropped, repeated and changed events and indices."""
    events = _steady_run(*base)
    for how, where, event, index in edits:
        at = where % len(events)
        name, episode, step = events[at]
        if how == "drop":
            del events[at]
        elif how == "repeat":
            events.insert(at, events[at])
        elif how == "event":
            events[at] = (event, episode, step)
        elif how == "episode":
            events[at] = (name, index, step)
        else:
            events[at] = (name, episode, index)
        if not events:
            break
    plain, fast = EventOrderChecker(), EventOrderChecker()
    for event, episode, step in events:
        expected = plain.feed(event, episode, step)
        consumed = (event == "before_step" and fast.before_step(episode, step)) or (
            event == "after_step" and fast.after_step(episode, step)
        )
        got = [] if consumed else fast.feed(event, episode, step)
        assert got == expected, (event, episode, step)
        assert fast.broken == plain.broken
    assert fast.finish() == plain.finish()
    assert fast.stopped == plain.stopped
