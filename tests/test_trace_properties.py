"""Properties of the trace checker against an independent oracle (EV clauses).

The checker (a DFA compiled from the machine-readable grammar) and the oracle (hand-written
recursive descent in ``tests/oracle.py``) must agree on every valid trace and every one-edit
mutant of one.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from oracle import EVENT_NAMES, Triple, oracle_reason, oracle_verdict
from strategies import (
    Mutant,
    cut_short,
    drop,
    duplicate,
    insert_unknown,
    mutants,
    mutated_traces,
    reindex,
    run_events,
    swap,
    valid_traces,
)

from marlspec import Event, check_trace
from marlspec.conformance.traces import check_trace_events
from marlspec.traces import dumps_record, iter_trace

EV = {f"EV-{n}" for n in range(1, 7)}

TWO_EPISODES = run_events([("steps", 2), ("failed_step", 1)], run_exception=False)
"""A small valid run used to build mutants by hand."""


def clauses(events: list[Triple]) -> list[str]:
    return [f.clause for f in check_trace_events(events).findings]


def write_trace(path: Path, events: list[Triple]) -> None:
    path.write_text("".join(dumps_record(*e) + "\n" for e in events), encoding="utf-8")


# -- the oracle itself ----------------------------------------------------------------------


def test_the_oracle_knows_exactly_the_events_of_marlspec() -> None:
    assert {e.value for e in Event} == EVENT_NAMES


@pytest.mark.parametrize(
    "events",
    [
        [("on_train_start", None, None), ("on_train_end", None, None)],
        run_events([], run_exception=True),
        run_events([("exception", 0), ("steps", 0), ("failed_step", 0)], run_exception=True),
        TWO_EPISODES,
    ],
)
def test_the_oracle_accepts_hand_written_valid_runs(events: list[Triple]) -> None:
    assert oracle_reason(events) is None


@pytest.mark.parametrize(
    "events",
    [
        [],
        [("on_train_end", None, None)],
        # a step after a failed step
        [
            ("on_train_start", None, None),
            ("on_episode_start", 0, None),
            ("on_reset", 0, None),
            ("before_step", 0, 0),
            ("on_exception", 0, 0),
            ("before_step", 0, 1),
            ("after_step", 0, 1),
            ("on_episode_end", 0, None),
            ("on_flush", 0, None),
            ("on_train_end", None, None),
        ],
        # an episode-level exception after on_reset
        [
            ("on_train_start", None, None),
            ("on_episode_start", 0, None),
            ("on_reset", 0, None),
            ("on_exception", 0, None),
            ("on_episode_end", 0, None),
            ("on_flush", 0, None),
            ("on_train_end", None, None),
        ],
        # two run-level exceptions
        [
            ("on_train_start", None, None),
            ("on_exception", None, None),
            ("on_exception", None, None),
            ("on_train_end", None, None),
        ],
    ],
)
def test_the_oracle_rejects_hand_written_invalid_runs(events: list[Triple]) -> None:
    assert oracle_reason(events) is not None


# -- agreement --------------------------------------------------------------------------


@settings(max_examples=100)
@given(valid_traces())
def test_every_valid_trace_passes_the_checker_and_the_oracle(events: list[Triple]) -> None:
    report = check_trace_events(events)
    assert report.passed, report.findings
    assert oracle_reason(events) is None


@settings(max_examples=200)
@given(mutated_traces())
@example(swap(TWO_EPISODES, 3))  # before_step, after_step exchanged
@example(duplicate(TWO_EPISODES, 0))  # on_train_start twice
@example(drop(TWO_EPISODES, 4))  # an after_step missing
@example(drop(TWO_EPISODES, len(TWO_EPISODES) - 4))  # a failed step's on_exception missing
def test_the_checker_and_the_oracle_agree_on_every_mutated_trace(events: list[Triple]) -> None:
    report = check_trace_events(events)
    assert report.passed == oracle_verdict(events), (oracle_reason(events), report.findings)


@settings(max_examples=100)
@given(mutated_traces())
def test_a_failing_mutated_trace_is_reported_under_ev_clauses_only(events: list[Triple]) -> None:
    report = check_trace_events(events)
    if not report.passed:
        found = {f.clause for f in report.findings}
        assert found
        assert found <= EV, found


# -- the clause each kind of edit maps to ---------------------------------------------------


@settings(max_examples=50)
@given(mutants(kinds=("insert_unknown",)))
def test_an_unknown_event_is_reported_as_ev_1_at_its_line(mutant: Mutant) -> None:
    findings = check_trace_events(mutant.events).findings
    assert [(f.clause, f.line) for f in findings[:1]] == [("EV-1", mutant.position + 1)]


@settings(max_examples=50)
@given(mutants(kinds=("cut_short",)))
def test_a_trace_cut_short_is_reported_as_ev_3_only(mutant: Mutant) -> None:
    assert clauses(mutant.events) == ["EV-3"]


def _scope(event: Triple) -> str:
    _, episode, step = event
    if episode is None:
        return "run"
    return "episode" if step is None else "step"


@settings(max_examples=50)
@given(mutants(kinds=("reindex",)))
def test_a_reindexed_event_is_reported_under_the_index_clause_of_its_field(
    mutant: Mutant,
) -> None:
    scope = _scope(mutant.original[mutant.position])
    found = set(clauses(mutant.events))
    if scope == "run" or (scope == "episode" and mutant.field == "step"):
        expected = {"EV-6"}  # a number where the scope says null
    elif mutant.field == "episode":
        expected = {"EV-4"}
    else:
        expected = {"EV-5"}
    assert found == expected


def test_an_unknown_event_name_yields_ev_1() -> None:
    assert clauses(insert_unknown(TWO_EPISODES, 3, "on_step")) == ["EV-1"]


def test_a_run_without_on_train_end_yields_ev_3() -> None:
    assert clauses(cut_short(TWO_EPISODES, len(TWO_EPISODES) - 1)) == ["EV-3"]


def test_an_empty_trace_yields_ev_3() -> None:
    assert clauses([]) == ["EV-3"]


def test_an_event_after_on_train_end_yields_ev_3() -> None:
    assert clauses(duplicate(TWO_EPISODES, len(TWO_EPISODES) - 1)) == ["EV-3"]


def test_a_reindexed_step_yields_ev_5() -> None:
    position = TWO_EPISODES.index(("before_step", 0, 1))
    assert set(clauses(reindex(TWO_EPISODES, position, "step", 5))) == {"EV-5"}


def test_an_after_step_with_another_step_index_yields_ev_5() -> None:
    position = TWO_EPISODES.index(("after_step", 0, 0))
    assert clauses(reindex(TWO_EPISODES, position, "step", 1)) == ["EV-5"]


def test_a_reindexed_episode_yields_ev_4() -> None:
    position = TWO_EPISODES.index(("on_episode_start", 1, None))
    assert set(clauses(reindex(TWO_EPISODES, position, "episode", 0))) == {"EV-4"}


def test_a_step_carrying_another_episode_index_yields_ev_4() -> None:
    position = TWO_EPISODES.index(("after_step", 0, 1))
    assert clauses(reindex(TWO_EPISODES, position, "episode", 1)) == ["EV-4"]


def test_a_run_level_event_with_an_episode_index_yields_ev_6() -> None:
    assert clauses(reindex(TWO_EPISODES, 0, "episode", 0)) == ["EV-6"]


def test_an_episode_level_event_with_a_step_index_yields_ev_6() -> None:
    position = TWO_EPISODES.index(("on_reset", 0, None))
    assert clauses(reindex(TWO_EPISODES, position, "step", 0)) == ["EV-6"]


def test_an_out_of_order_event_yields_ev_2() -> None:
    position = TWO_EPISODES.index(("before_step", 0, 0))
    assert clauses(swap(TWO_EPISODES, position)) == ["EV-2"]


# -- round trip through a trace file ----------------------------------------------------


@settings(max_examples=50)
@given(st.one_of(valid_traces(), mutated_traces()))
def test_a_trace_written_to_a_file_reads_back_and_checks_the_same(
    tmp_path_factory: pytest.TempPathFactory, events: list[Triple]
) -> None:
    path = tmp_path_factory.mktemp("trace") / "run.jsonl"
    write_trace(path, events)
    assert [(r.event, r.episode, r.step) for r in iter_trace(path)] == events
    from_file = check_trace(path)
    in_memory = check_trace_events(events)
    assert from_file.passed == in_memory.passed == oracle_verdict(events)
    assert [f.clause for f in from_file.findings] == [f.clause for f in in_memory.findings]
    assert from_file.meta["events"] == len(events)
