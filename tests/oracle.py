"""An independent oracle for the event-trace rules of spec v1.

Written by hand from the grammar in DESIGN.md, without ``marlspec.checks`` or
``marlspec.spec.grammar``, so that property tests can compare the compiled automaton with a
second, differently built reading of the same rules::

    run          := on_train_start episode* [on_exception] on_train_end
    episode      := on_episode_start ( on_reset step* [failed_step] | on_exception )
                    on_episode_end on_flush
    step         := before_step after_step
    failed_step  := before_step on_exception

Index rules: episodes count 0, 1, 2, ... in run order and every episode- and step-scope event
carries its episode's index; steps count 0, 1, 2, ... within an episode and ``before_step`` and
the ``after_step``/``on_exception`` closing it carry the same indices; run-level events carry
``(None, None)``; episode-level events carry step ``None``.
"""

from __future__ import annotations

__all__ = ["EVENT_NAMES", "Triple", "oracle_reason", "oracle_verdict"]

Triple = tuple[str, int | None, int | None]

TRAIN_START = "on_train_start"
EPISODE_START = "on_episode_start"
RESET = "on_reset"
BEFORE_STEP = "before_step"
AFTER_STEP = "after_step"
EPISODE_END = "on_episode_end"
FLUSH = "on_flush"
TRAIN_END = "on_train_end"
EXCEPTION = "on_exception"

EVENT_NAMES: frozenset[str] = frozenset(
    {
        TRAIN_START,
        EPISODE_START,
        RESET,
        BEFORE_STEP,
        AFTER_STEP,
        EPISODE_END,
        FLUSH,
        TRAIN_END,
        EXCEPTION,
    }
)
"""The vocabulary, spelled out here (a test compares it with ``marlspec.Event``)."""


class _Reject(Exception):
    """The trace breaks a rule; the message says which."""


def _is_index(value: object, expected: int) -> bool:
    return type(value) is int and value == expected


class _Parser:
    """Recursive descent over a list of triples, one method per production."""

    def __init__(self, events: list[Triple]) -> None:
        self.events = events
        self.pos = 0

    def peek(self) -> str | None:
        return self.events[self.pos][0] if self.pos < len(self.events) else None

    def take(self, name: str) -> tuple[int | None, int | None]:
        if self.pos >= len(self.events):
            raise _Reject(f"trace ends where {name} is expected")
        event, episode, step = self.events[self.pos]
        if event != name:
            raise _Reject(f"position {self.pos}: expected {name}, got {event!r}")
        self.pos += 1
        return episode, step

    # -- scopes ------------------------------------------------------------------------

    def take_run_level(self, name: str) -> None:
        episode, step = self.take(name)
        if episode is not None or step is not None:
            raise _Reject(f"run-level {name} carries ({episode!r}, {step!r})")

    def take_episode_level(self, name: str, index: int) -> None:
        episode, step = self.take(name)
        if not _is_index(episode, index) or step is not None:
            raise _Reject(f"{name} of episode {index} carries ({episode!r}, {step!r})")

    def take_step_level(self, name: str, index: int, number: int) -> None:
        episode, step = self.take(name)
        if not _is_index(episode, index) or not _is_index(step, number):
            raise _Reject(f"{name} of step {index}/{number} carries ({episode!r}, {step!r})")

    # -- productions -------------------------------------------------------------------

    def run(self) -> None:
        self.take_run_level(TRAIN_START)
        index = 0
        while self.peek() == EPISODE_START:
            self.episode(index)
            index += 1
        if self.peek() == EXCEPTION:
            self.take_run_level(EXCEPTION)
        self.take_run_level(TRAIN_END)
        if self.pos != len(self.events):
            raise _Reject(f"position {self.pos}: events after on_train_end")

    def episode(self, index: int) -> None:
        self.take_episode_level(EPISODE_START, index)
        if self.peek() == RESET:
            self.take_episode_level(RESET, index)
            number = 0
            while self.peek() == BEFORE_STEP:
                if not self.step(index, number):
                    break  # a failed step is the last one of its episode
                number += 1
        else:
            self.take_episode_level(EXCEPTION, index)
        self.take_episode_level(EPISODE_END, index)
        self.take_episode_level(FLUSH, index)

    def step(self, index: int, number: int) -> bool:
        """``step`` or ``failed_step``; True for a complete step."""
        self.take_step_level(BEFORE_STEP, index, number)
        if self.peek() == EXCEPTION:
            self.take_step_level(EXCEPTION, index, number)
            return False
        self.take_step_level(AFTER_STEP, index, number)
        return True


def oracle_reason(events: list[Triple]) -> str | None:
    """Why ``events`` is not a valid trace, or ``None`` when it is."""
    try:
        _Parser(list(events)).run()
    except _Reject as err:
        return str(err)
    return None


def oracle_verdict(events: list[Triple]) -> bool:
    """Whether ``events`` is a valid run (True) by the grammar and the index rules."""
    return oracle_reason(events) is None
