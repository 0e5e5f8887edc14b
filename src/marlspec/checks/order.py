"""The event-order automaton, compiled from the machine-readable grammar.

:class:`EventOrderChecker` consumes ``(event, episode, step)`` triples, from a running trainer or
from a trace file, and reports EV findings: unknown events (EV-1), order (EV-2), a run cut short
or continued past ``on_train_end`` (EV-3), and the index rules (EV-4 to EV-6).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cache

from marlspec.contracts.events import Event, Scope
from marlspec.errors import SpecError
from marlspec.spec.grammar import (
    GRAMMAR,
    PRODUCTION_SCOPES,
    START,
    Alt,
    Expr,
    Opt,
    Ref,
    Seq,
    Star,
    Sym,
)

from .findings import Finding

__all__ = ["Automaton", "EventOrderChecker", "compile_grammar"]


@dataclass(slots=True)
class _Nfa:
    eps: list[list[int]] = field(default_factory=list)
    edges: list[list[tuple[Event, int, Scope]]] = field(default_factory=list)

    def state(self) -> int:
        self.eps.append([])
        self.edges.append([])
        return len(self.eps) - 1

    def build(self, expr: Expr, scope: Scope, start: int, end: int) -> None:
        match expr:
            case Sym(event):
                self.edges[start].append((event, end, scope))
            case Ref(name):
                self.build(GRAMMAR[name], PRODUCTION_SCOPES[name], start, end)
            case Seq(items):
                here = start
                for i, item in enumerate(items):
                    there = end if i == len(items) - 1 else self.state()
                    self.build(item, scope, here, there)
                    here = there
            case Alt(options):
                for option in options:
                    self.build(option, scope, start, end)
            case Opt(item):
                self.eps[start].append(end)
                self.build(item, scope, start, end)
            case Star(item):
                loop = self.state()
                self.eps[start].append(loop)
                self.eps[loop].append(end)
                self.build(item, scope, loop, loop)

    def closure(self, states: Iterable[int]) -> frozenset[int]:
        seen = set(states)
        todo = list(seen)
        while todo:
            for nxt in self.eps[todo.pop()]:
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
        return frozenset(seen)


@dataclass(frozen=True, slots=True)
class Automaton:
    """A DFA over events; each transition also says the scope of the event it consumes.

    Attributes:
        start: the initial state.
        accepting: states in which a run is complete.
        transitions: ``(state, event) -> (next state, scope)``.
    """

    start: int
    accepting: frozenset[int]
    transitions: dict[tuple[int, Event], tuple[int, Scope]]

    def allowed(self, state: int) -> list[Event]:
        """Events allowed in ``state``, in the grammar's vocabulary order."""
        return [e for e in Event if (state, e) in self.transitions]


@cache
def compile_grammar() -> Automaton:
    """Compile :data:`~marlspec.spec.grammar.GRAMMAR` into a DFA (subset construction).

    Raises:
        SpecError: if the grammar is ambiguous about the scope of an event.
    """
    nfa = _Nfa()
    q0, qf = nfa.state(), nfa.state()
    nfa.build(GRAMMAR[START], PRODUCTION_SCOPES[START], q0, qf)
    start = nfa.closure([q0])
    ids: dict[frozenset[int], int] = {start: 0}
    todo = [start]
    transitions: dict[tuple[int, Event], tuple[int, Scope]] = {}
    while todo:
        current = todo.pop()
        moves: dict[Event, tuple[set[int], set[Scope]]] = {}
        for q in current:
            for event, target, scope in nfa.edges[q]:
                targets, scopes = moves.setdefault(event, (set(), set()))
                targets.add(target)
                scopes.add(scope)
        for event, (targets, scopes) in moves.items():
            if len(scopes) != 1:
                raise SpecError(f"grammar is ambiguous about the scope of {event}: {scopes}")
            nxt = nfa.closure(targets)
            if nxt not in ids:
                ids[nxt] = len(ids)
                todo.append(nxt)
            transitions[(ids[current], event)] = (ids[nxt], scopes.pop())
    accepting = frozenset(i for s, i in ids.items() if qf in s)
    return Automaton(0, accepting, transitions)


@cache
def _step_moves() -> tuple[dict[int, int], dict[int, int]]:
    """The DFA's ``before_step`` and ``after_step`` moves of step scope, ``state -> next``."""
    moves: tuple[dict[int, int], dict[int, int]] = ({}, {})
    for (state, event), (target, scope) in compile_grammar().transitions.items():
        if scope is Scope.STEP and event in (Event.BEFORE_STEP, Event.AFTER_STEP):
            moves[event is Event.AFTER_STEP][state] = target
    return moves


class EventOrderChecker:
    """Checks a stream of events against the grammar and the index rules.

    Feed events with :meth:`feed`, then call :meth:`finish`. After the first order violation
    (EV-1, EV-2 or EV-3) the stream has no meaning left, so the checker reports nothing more.
    Index violations (EV-4 to EV-6) are reported and the checker re-synchronises on the index
    it was given, so one wrong index yields one finding, not a cascade.

    :attr:`stopped` is the order violation after which nothing was checked: a report must show
    the clauses it did not get to check as not checked, never as passed.
    """

    __slots__ = (
        "_after",
        "_auto",
        "_before",
        "_broken",
        "_episode",
        "_line",
        "_next_episode",
        "_next_step",
        "_open_step",
        "_seen",
        "_state",
        "_stopped",
    )

    def __init__(self) -> None:
        self._auto = compile_grammar()
        self._before, self._after = _step_moves()
        self._state = self._auto.start
        self._broken = False
        self._seen = 0
        self._line: int | None = None
        self._episode: int | None = None
        self._next_episode = 0
        self._next_step = 0
        self._open_step: int | None = None
        self._stopped: Finding | None = None

    @property
    def broken(self) -> bool:
        """Whether an order violation has been reported."""
        return self._broken

    @property
    def stopped(self) -> Finding | None:
        """The order violation that ended the check (EV-1, EV-2 or EV-3), if one did."""
        return self._stopped

    def feed(
        self,
        event: Event | str,
        episode: int | None,
        step: int | None,
        *,
        line: int | None = None,
    ) -> list[Finding]:
        """Check one event; return the findings it causes (usually none)."""
        if self._broken:
            return []
        self._seen += 1
        self._line = line
        try:
            ev = event if type(event) is Event else Event(event)
        except ValueError:
            known = ", ".join(e.value for e in Event)
            return self._break(
                "EV-1", f"unknown event {event!r}; the events are: {known}", episode, step
            )
        move = self._auto.transitions.get((self._state, ev))
        if move is None:
            if self._state in self._auto.accepting:
                return self._break(
                    "EV-3",
                    f"{ev.value} after on_train_end: a run ends with on_train_end",
                    episode,
                    step,
                )
            expected = " or ".join(e.value for e in self._auto.allowed(self._state))
            return self._break(
                "EV-2", f"{ev.value} is not allowed here; expected {expected}", episode, step
            )
        self._state, scope = move
        if scope is Scope.STEP and episode == self._episode:  # every step of a valid stream
            if ev is Event.AFTER_STEP and step == self._open_step:
                return []
            if ev is Event.BEFORE_STEP and step == self._next_step:
                self._open_step = step
                self._next_step += 1
                return []
        return self._check_indices(ev, scope, episode, step)

    def before_step(self, episode: int | None, step: int | None) -> bool:
        """A ``before_step`` of the steady case (allowed here, in the episode, at the step
        expected next) consumed as :meth:`feed` consumes it, with nothing to report: True.
        False: nothing was done; :meth:`feed` it."""
        target = self._before.get(self._state)
        if target is None or self._broken or episode != self._episode or step != self._next_step:
            return False
        self._state = target
        self._seen += 1
        self._line = None
        self._open_step = step
        self._next_step += 1
        return True

    def after_step(self, episode: int | None, step: int | None) -> bool:
        """As :meth:`before_step`, for an ``after_step`` of the step that is open."""
        target = self._after.get(self._state)
        if target is None or self._broken or episode != self._episode or step != self._open_step:
            return False
        self._state = target
        self._seen += 1
        self._line = None
        return True

    def finish(self) -> list[Finding]:
        """Report a run that is not complete (EV-3). Call once, after the last event."""
        if self._broken or self._state in self._auto.accepting:
            return []
        if self._seen == 0:
            return self._break("EV-3", "no events: a run starts with on_train_start", None, None)
        expected = " or ".join(e.value for e in self._auto.allowed(self._state))
        return self._break("EV-3", f"the run is cut short; expected {expected} next", None, None)

    def _break(
        self, clause_id: str, message: str, episode: int | None, step: int | None
    ) -> list[Finding]:
        self._broken = True
        self._stopped = Finding(clause_id, message, episode=episode, step=step, line=self._line)
        return [self._stopped]

    def _finding(
        self, clause_id: str, message: str, episode: int | None, step: int | None
    ) -> Finding:
        return Finding(clause_id, message, episode=episode, step=step, line=self._line)

    def _check_indices(
        self, ev: Event, scope: Scope, episode: int | None, step: int | None
    ) -> list[Finding]:
        out: list[Finding] = []
        if scope is Scope.RUN:
            if episode is not None or step is not None:
                out.append(
                    self._finding(
                        "EV-6",
                        f"run-level {ev.value} must carry episode null and step null, "
                        f"got episode={episode!r}, step={step!r}",
                        episode,
                        step,
                    )
                )
            return out
        if scope is Scope.EPISODE and step is not None:
            out.append(
                self._finding(
                    "EV-6",
                    f"episode-level {ev.value} must carry step null, got step={step!r}",
                    episode,
                    step,
                )
            )
        if ev is Event.EPISODE_START:
            if episode != self._next_episode:
                out.append(
                    self._finding(
                        "EV-4",
                        f"on_episode_start has episode={episode!r}; expected "
                        f"{self._next_episode} (episodes count 0, 1, 2, ... in a run)",
                        episode,
                        step,
                    )
                )
            self._episode = episode
            self._next_episode = (episode if isinstance(episode, int) else self._next_episode) + 1
            self._next_step = 0
            return out
        if episode != self._episode:
            out.append(
                self._finding(
                    "EV-4",
                    f"{ev.value} has episode={episode!r} inside episode {self._episode!r}",
                    episode,
                    step,
                )
            )
        if scope is Scope.STEP:
            out.extend(self._check_step(ev, episode, step))
        return out

    def _check_step(self, ev: Event, episode: int | None, step: int | None) -> list[Finding]:
        if ev is Event.BEFORE_STEP:
            found = []
            if step != self._next_step:
                found.append(
                    self._finding(
                        "EV-5",
                        f"before_step has step={step!r}; expected {self._next_step} "
                        "(steps count 0, 1, 2, ... in an episode)",
                        episode,
                        step,
                    )
                )
            self._open_step = step
            self._next_step = (step if isinstance(step, int) else self._next_step) + 1
            return found
        if step != self._open_step:
            return [
                self._finding(
                    "EV-5",
                    f"{ev.value} has step={step!r} but its before_step had "
                    f"step={self._open_step!r}",
                    episode,
                    step,
                )
            ]
        return []
