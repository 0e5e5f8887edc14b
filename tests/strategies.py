"""Hypothesis strategies for event traces: valid runs from the grammar, and one-edit mutants.

Like the oracle, these spell the grammar out by hand instead of reading
``marlspec.spec.grammar``, so a mistake in the machine-readable grammar cannot hide in both.
"""

from __future__ import annotations

from dataclasses import dataclass

from hypothesis import strategies as st
from oracle import EVENT_NAMES, Triple

__all__ = [
    "MUTATIONS",
    "Mutant",
    "cut_short",
    "drop",
    "duplicate",
    "insert_unknown",
    "mutants",
    "mutated_traces",
    "reindex",
    "swap",
    "valid_traces",
]

MUTATIONS: tuple[str, ...] = (
    "drop",
    "duplicate",
    "swap",
    "reindex",
    "insert_unknown",
    "cut_short",
)
"""The one-edit mutations :func:`mutants` applies."""

RUN_LEVEL = (None, None)


@dataclass(frozen=True, slots=True)
class Mutant:
    """A valid trace after one edit.

    Attributes:
        kind: one of :data:`MUTATIONS`.
        original: the valid trace before the edit.
        events: the trace after it (it may still be valid, e.g. a swap of two equal events).
        position: the index of the edited event in ``original`` (for ``cut_short``: the new
            length).
        field: for ``reindex``, ``"episode"`` or ``"step"``.
    """

    kind: str
    original: list[Triple]
    events: list[Triple]
    position: int
    field: str | None = None


# -- valid traces -------------------------------------------------------------------------


def episode_events(index: int, body: str, steps: int) -> list[Triple]:
    """One episode: ``body`` is ``"steps"``, ``"failed_step"`` or ``"exception"``."""
    out: list[Triple] = [("on_episode_start", index, None)]
    if body == "exception":
        out.append(("on_exception", index, None))
    else:
        out.append(("on_reset", index, None))
        for number in range(steps):
            out += [("before_step", index, number), ("after_step", index, number)]
        if body == "failed_step":
            out += [("before_step", index, steps), ("on_exception", index, steps)]
    out += [("on_episode_end", index, None), ("on_flush", index, None)]
    return out


def run_events(episodes: list[tuple[str, int]], *, run_exception: bool) -> list[Triple]:
    """A whole run from ``(body, steps)`` per episode."""
    out: list[Triple] = [("on_train_start", *RUN_LEVEL)]
    for index, (body, steps) in enumerate(episodes):
        out += episode_events(index, body, steps)
    if run_exception:
        out.append(("on_exception", *RUN_LEVEL))
    out.append(("on_train_end", *RUN_LEVEL))
    return out


_EPISODE = st.tuples(
    st.sampled_from(["steps", "steps", "failed_step", "exception"]),
    st.integers(min_value=0, max_value=5),
)


def valid_traces(max_episodes: int = 4) -> st.SearchStrategy[list[Triple]]:
    """Valid runs: several episodes of complete steps, failed steps, episode-level exceptions,
    and sometimes a run-level exception."""
    return st.builds(
        lambda episodes, exc: run_events(episodes, run_exception=exc),
        st.lists(_EPISODE, max_size=max_episodes),
        st.booleans(),
    )


# -- one-edit mutations (plain functions, so tests can build mutants by hand) ---------------


def drop(events: list[Triple], position: int) -> list[Triple]:
    """``events`` without the event at ``position``."""
    return events[:position] + events[position + 1 :]


def duplicate(events: list[Triple], position: int) -> list[Triple]:
    """``events`` with the event at ``position`` written twice."""
    return events[: position + 1] + events[position:]


def swap(events: list[Triple], position: int) -> list[Triple]:
    """``events`` with the events at ``position`` and ``position + 1`` exchanged."""
    out = list(events)
    out[position], out[position + 1] = out[position + 1], out[position]
    return out


def reindex(events: list[Triple], position: int, field: str, value: int | None) -> list[Triple]:
    """``events`` with the ``field`` (``"episode"`` or ``"step"``) at ``position`` set to
    ``value``."""
    event, episode, step = events[position]
    edited = (event, value, step) if field == "episode" else (event, episode, value)
    return [*events[:position], edited, *events[position + 1 :]]


def insert_unknown(events: list[Triple], position: int, name: str) -> list[Triple]:
    """``events`` with an event called ``name`` before ``position`` (indices of its
    neighbour)."""
    _, episode, step = events[min(position, len(events) - 1)]
    return [*events[:position], (name, episode, step), *events[position:]]


def cut_short(events: list[Triple], length: int) -> list[Triple]:
    """The first ``length`` events."""
    return events[:length]


unknown_names = st.one_of(
    st.sampled_from(["on_step", "before_reset", "After_Step", "on_train_start ", "", "flush"]),
    st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12),
).filter(lambda name: name not in EVENT_NAMES)
"""Event names outside the vocabulary."""


def _other_index(current: int | None) -> st.SearchStrategy[int | None]:
    numbers = st.integers(min_value=0, max_value=6)
    if current is None:
        return numbers
    return st.one_of(st.none(), numbers.filter(lambda n: n != current))


@st.composite
def mutants(draw: st.DrawFn, kinds: tuple[str, ...] = MUTATIONS, max_episodes: int = 4) -> Mutant:
    """A valid trace with one edit of a kind drawn from ``kinds``."""
    original = draw(valid_traces(max_episodes))
    kind = draw(st.sampled_from(kinds))
    last = len(original) - 1
    if kind == "drop":
        position = draw(st.integers(0, last))
        return Mutant(kind, original, drop(original, position), position)
    if kind == "duplicate":
        position = draw(st.integers(0, last))
        return Mutant(kind, original, duplicate(original, position), position)
    if kind == "swap":
        position = draw(st.integers(0, last - 1))
        return Mutant(kind, original, swap(original, position), position)
    if kind == "reindex":
        position = draw(st.integers(0, last))
        field = draw(st.sampled_from(["episode", "step"]))
        current = original[position][1 if field == "episode" else 2]
        value = draw(_other_index(current))
        return Mutant(kind, original, reindex(original, position, field, value), position, field)
    if kind == "insert_unknown":
        position = draw(st.integers(0, last + 1))
        name = draw(unknown_names)
        return Mutant(kind, original, insert_unknown(original, position, name), position)
    if kind == "cut_short":
        length = draw(st.integers(0, last))
        return Mutant(kind, original, cut_short(original, length), length)
    raise ValueError(f"unknown mutation {kind!r}; expected one of {MUTATIONS}")


def mutated_traces(kinds: tuple[str, ...] = MUTATIONS) -> st.SearchStrategy[list[Triple]]:
    """Valid traces after one edit; the result may still be valid (the oracle decides)."""
    return mutants(kinds).map(lambda mutant: mutant.events)
