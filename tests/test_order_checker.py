"""The event-order automaton: compiled from the grammar, with the index rules."""

from __future__ import annotations

import pytest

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
