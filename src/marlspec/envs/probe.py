"""The integrity probe: an env that mutates what it was given or what it returned (TC-6, TC-7).

The adapters call :meth:`IntegrityProbe.send` with the joint action before the env's step and
:meth:`IntegrityProbe.received` with the raw and the frozen observations after every reset and
step. The probe keeps the raw objects and a frozen copy of each, and compares them again later:

* TC-6: the joint action's dict and each action after the step that was handed them; and each
  mutable action (an array, a dict: not an immutable number) again after each of the next
  ``depth`` calls, for an env that keeps an action and edits it later (``self.prev *= 0.5``).
  What it is compared with is its state just before each of those calls (its bytes, for a plain
  array): a change between two calls, while the env was not running, is not the env's (an agent
  that reuses its output buffer rewrites the array it answered with, and the env was handed
  that very array) and is taken as the new state.
* TC-7: each observation returned (that was copied) at the next call, and with ``depth`` more
  than one at each of the next ``depth`` calls (:class:`WindowedIntegrityProbe`, which also
  remembers the arrays of the whole episode, plain or in a dict, tuple or list observation,
  for a ring of more reused buffers); and, at a reset, once the env's ``reset()`` returned (a
  buffer of the previous episode cleared or rewritten while resetting).

Both are forgotten at a reset, after that comparison (an action edited while resetting is not
seen).
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import numpy as np

from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding, FindingLog, brief
from marlspec.contracts.frozen import freeze
from marlspec.contracts.nested import NESTED, UNPAIRED, nested_arrays

__all__ = ["IntegrityProbe", "WindowedIntegrityProbe"]

_ndarray = np.ndarray


class IntegrityProbe:
    """Catches an env that mutates what it was given or what it returned (TC-6, TC-7).

    The probe keeps the raw objects of the previous outcome and a frozen copy of each; when the
    raw object no longer equals its copy at the next step, the env has rewritten history (a reused
    buffer). For the joint action it compares the dict the env received with its copy after the
    call, and each mutable action again after the next call (an env that keeps the array and
    edits it one step later).
    """

    __slots__ = ("_before", "_calls", "_depth", "_handed", "_last_obs", "_log", "_sent")

    def __init__(self, log: FindingLog) -> None:
        self._log = log
        self._last_obs: list[tuple[Any, Any, Any]] = []
        self._sent: tuple[dict[Any, Any], Mapping[Any, Any]] | None = None  # (handed, copy)
        self._depth = 1
        """Calls after the one it was handed at which a mutable action is compared again."""
        self._handed: list[tuple[int, Any, Any]] = []
        """The mutable actions of earlier calls still compared: ``(call, agent, action)``."""
        self._before: list[tuple[int, Any, Any, Any]] = []
        """Those actions with their state just before this call (:func:`_state`)."""
        self._calls = 0
        """Calls counted while actions are compared (only the differences matter)."""

    def reset(self) -> None:
        """The env was reset: called once its ``reset()`` returned, before :meth:`received` gets
        the reset's observations. The previous episode's last observations are compared with
        their copies first (TC-7: a reset that rewrote a buffer it had returned, such as a frame
        stack cleared in place), then the episode is forgotten."""
        found = _rewritten_by_reset([(1, self._last_obs)], set())
        self._forget()
        if found:
            self._log.report(found)

    def _forget(self) -> None:
        """Forget the previous episode (what :meth:`reset` does once it has compared)."""
        self._last_obs = []
        self._sent = None
        self._handed = []
        self._before = []

    def send(
        self, actions: Mapping[Any, Any], frozen: Mapping[Any, Any] | None = None
    ) -> dict[Any, Any]:
        """The dict to hand the env (``actions`` itself when it is a dict: the adapter's caller
        hands it over, see :meth:`EnvAdapter.step`); remember a frozen copy of it: ``frozen``
        when the caller made one before the call, else one of its own."""
        if self._handed:  # their state now: what changed since the last call, no env call did
            # loops, not comprehensions, on this path: each comprehension is a call (3.11)
            before = self._before = []
            for call, agent, raw in self._handed:
                state = (  # a plain array's inline (_state: a call costs as much again)
                    (raw.dtype, raw.shape, raw.tobytes()) if type(raw) is _ndarray else _state(raw)
                )
                before.append((call, agent, raw, state))
            self._handed = []
        sent = actions if type(actions) is dict else dict(actions)
        if frozen is not None:
            self._sent = (sent, frozen)
            return sent
        for value in sent.values():
            if type(value) is not int and type(value) not in _SCALAR_ACTIONS:
                self._sent = (sent, {k: freeze(v) for k, v in sent.items()})
                return sent
        self._sent = (sent, dict(sent))  # immutable numbers: the probe's own copy keeps them
        return sent

    def received(self, raw_observations: Mapping[Any, Any], frozen: Mapping[Any, Any]) -> None:
        """Check the previous outcome against its copies, then remember this one.

        An observation whose frozen value is the raw object itself was taken in place
        (:func:`~marlspec.contracts.frozen.take_mapping`: nothing but the handed-over dict held
        it, and it is read-only now), so the env has no way to change it: it is not remembered.
        Every copied one is, with its copy.
        """
        found: list[Finding] = self._changed_later() if self._before else []
        last = self._last_obs
        kept: list[tuple[Any, Any, Any]] = []
        for agent, copy in frozen.items():
            raw = raw_observations[agent]
            if raw is not copy:
                kept.append((agent, raw, copy))
        self._last_obs = kept
        if self._sent is not None:
            sent, copy = self._sent
            self._sent = None
            # numbers only, equal by ==: what values_equal says too (it is == for them)
            for value in sent.values():
                if type(value) is not int and type(value) not in _SCALAR_ACTIONS:
                    now = _action_findings(sent, copy)
                    found += now
                    # the mutable actions, compared again after each of the next depth calls
                    # (but one whose change was just reported, and one the env added)
                    changed = {f.agent for f in now} if now else ()
                    handed, call = self._handed, self._calls
                    for agent, raw in sent.items():
                        if (
                            type(raw) is not int
                            and type(raw) not in _SCALAR_ACTIONS
                            and raw is not copy.get(agent)
                            and (not now or (agent in copy and str(agent) not in changed))
                        ):
                            handed.append((call, agent, raw))
                    break
            else:
                try:
                    differ = sent != copy
                except ValueError:  # an array where a number was handed: ambiguous as a bool
                    differ = True
                if differ:
                    found += _action_findings(sent, copy)
        ndarray = _ndarray
        for agent, raw, copy in last:
            if (  # the case of nearly every observation: a plain array with the same bytes
                type(raw) is ndarray
                and type(copy) is ndarray
                and ((dtype := raw.dtype) is copy.dtype or dtype == copy.dtype)
                and raw.shape == copy.shape
                and raw.tobytes() == copy.tobytes()
            ) or values_equal(raw, copy):
                continue
            found.append(
                Finding(
                    "TC-7",
                    f"the env changed the observation of {agent!r} it returned one call "
                    "earlier (a reused buffer); return a fresh array (obs.copy()) each step",
                    agent=str(agent),
                )
            )
        if found:
            self._log.report(found)

    def _changed_later(self) -> list[Finding]:
        """TC-6 for the actions of earlier calls that this call changed (they differ from their
        state just before it); those compared ``depth`` calls after theirs, and those reported,
        are not compared again. An action handed again at this call is left to the comparison
        of this call's joint action, and each action object is reported once."""
        self._calls += 1
        calls, depth = self._calls, self._depth
        found: list[Finding] = []
        kept = self._handed  # those this call handed are added after this
        reported: set[int] = set()
        ndarray = _ndarray
        for call, agent, raw, before in self._before:
            if (  # a plain array's state, inline (_same_state)
                type(raw) is ndarray
                and type(before) is tuple
                and raw.tobytes() == before[2]
                and raw.dtype is before[0]
                and raw.shape == before[1]
            ) or _same_state(raw, before):
                if calls - call < depth:
                    kept.append((call, agent, raw))
                continue
            handed = self._sent[0].values() if self._sent is not None else ()
            if id(raw) in reported or any(value is raw for value in handed):
                continue
            reported.add(id(raw))
            ago = calls - call
            found.append(
                Finding(
                    "TC-6",
                    f"the env changed the action of {agent!r} it was handed "
                    f"{'one call' if ago == 1 else f'{ago} calls'} earlier, during this call "
                    f"(it kept the action and edited it in place): was {brief(_shown(before))}, "
                    f"now {brief(raw)}; copy an action before keeping it (np.array(action))",
                    agent=str(agent),
                )
            )
        self._before = []
        return found


class WindowedIntegrityProbe(IntegrityProbe):
    """The probe of ``marlspec check``'s env host: it also keeps the ``depth - 1`` outcomes
    before the previous one and compares each at every step, so a buffer reused every second to
    ``depth``-th step (double buffering) is found too, at the step that rewrote it; and it
    compares each mutable action after each of the ``depth`` calls after the one it was handed
    (the trainer's strict validation uses :class:`IntegrityProbe`: one call back, for both).
    This costs a comparison per kept outcome and action on every step.

    Past the window, it remembers the arrays the env returned as observations this episode:
    plain arrays, and the arrays in a dict, tuple or list observation (gymnasium ``Dict`` and
    ``Tuple`` spaces; :func:`_leaves`, each with its place, ``obs['image']``), those of the
    latest :data:`SEEN_PER_AGENT` observations per agent, at most :data:`SEEN_BYTES` of them and
    their copies. When the env returns one of those very arrays again, its contents are compared
    with the copy taken when it was last handed out, so a ring of more than ``depth`` reused
    buffers is found at the call that hands a buffer out again; and at a reset every one of
    them is compared once more. An array is held by the probe while it is remembered (its id
    cannot be reused by another object meanwhile)."""

    __slots__ = ("_calls_seen", "_older", "_seen", "_seen_bytes", "_seen_limit", "_seen_slots")

    def __init__(self, log: FindingLog, depth: int) -> None:
        super().__init__(log)
        self._depth = max(depth, 1)
        self._older: collections.deque[list[tuple[Any, Any, Any]]] = collections.deque(
            maxlen=max(depth - 1, 0)
        )
        self._seen: dict[int, tuple[Any, Any, int, Any, int, tuple[Any, ...]]] = {}
        """``id(array) -> (array, frozen copy, call, agent, bytes held, path)``: the arrays
        returned this episode, least recently handed out first, each with its copy when it was
        last handed out, and its place in the observation (``()``: the observation itself)."""
        self._seen_slots: dict[Any, int] = {}
        """Per agent, the most arrays remembered of one of its observations (1 for a plain
        array): :data:`SEEN_PER_AGENT` observations of it are that many arrays."""
        self._seen_limit = 0
        """How many arrays are remembered at most: :data:`SEEN_PER_AGENT` times the slots."""
        self._seen_bytes = 0
        self._calls_seen = 0
        """Outcomes received this episode (what ``call`` above counts)."""

    def reset(self) -> None:
        calls = self._calls_seen + 1  # the reset is the call after the last one received
        reported: set[tuple[str, int]] = set()
        window = [(1, self._last_obs), *enumerate(self._older, start=2)]
        found = _rewritten_by_reset(window, reported)
        for raw, copy, call, agent, _held, path in self._seen.values():
            key = (str(agent), id(raw))  # handed out longer ago than the window looks
            if calls - call > self._depth and key not in reported and not _unchanged(raw, copy):
                reported.add(key)
                found.append(_rewritten(agent, calls - call, ", in reset()", path=path))
        self._forget()
        self._older.clear()
        self._seen = {}
        self._seen_slots = {}
        self._seen_limit = 0
        self._seen_bytes = 0
        self._calls_seen = 0
        if found:
            self._log.report(found)

    def received(self, raw_observations: Mapping[Any, Any], frozen: Mapping[Any, Any]) -> None:
        last = self._last_obs
        earlier, changed = _changed_earlier(self._older)
        super().received(raw_observations, frozen)  # compares and reports the previous one
        # what the previous outcome still holds unchanged is compared again later; a change
        # just reported is not
        unchanged = []
        for entry in last:
            if values_equal(entry[1], entry[2]):
                unchanged.append(entry)
            else:
                changed.append(entry[1])
        self._older.appendleft(unchanged)
        self._calls_seen += 1
        seen = self._seen
        for raw in changed:  # reported: the arrays are not compared again past the window
            arrays = [raw] if type(raw) is _ndarray else [leaf for _, leaf, _ in _leaves(raw)]
            for array in arrays:
                kept = seen.get(id(array))
                if kept is not None and kept[0] is array:
                    del seen[id(array)]
                    self._seen_bytes -= kept[4]
        again = self._remember(self._last_obs)
        if earlier or again:
            self._log.report(earlier + again)

    def _remember(self, kept: list[tuple[Any, Any, Any]]) -> list[Finding]:
        """Remember the arrays of this outcome (plain, or in a dict, tuple or list
        observation); TC-7 for one handed out again that no longer holds what it held when it
        was handed out longer ago than the window looks."""
        found: list[Finding] = []
        seen, call, depth, slots = self._seen, self._calls_seen, self._depth, self._seen_slots
        for agent, raw, copy in kept:
            if type(raw) is not _ndarray:
                if isinstance(raw, NESTED):
                    found += self._remember_leaves(agent, raw, copy)
                continue
            # nearly every observation: the array itself, inline (_remember_leaves' loop body;
            # a call per observation costs as much again)
            before = seen.pop(id(raw), None)
            if before is not None:
                self._seen_bytes -= before[4]
                if before[0] is raw and call - before[2] > depth and not _unchanged(raw, before[1]):
                    found.append(_rewritten(before[3], call - before[2], "", again=True))
            held = _held_bytes(raw)
            seen[id(raw)] = (raw, copy, call, agent, held, _WHOLE)
            self._seen_bytes += held
            if agent not in slots:
                slots[agent] = 1
                self._seen_limit += SEEN_PER_AGENT
        limit = self._seen_limit
        while seen and (len(seen) > limit or self._seen_bytes > SEEN_BYTES):
            oldest = seen.pop(next(iter(seen)))
            self._seen_bytes -= oldest[4]
        return found

    def _remember_leaves(self, agent: Any, whole: Any, frozen: Any) -> list[Finding]:
        """:meth:`_remember` for the arrays in a dict, tuple or list observation ``whole`` of
        ``agent`` (:func:`_leaves`; ``frozen`` its copy), each found by its place in it."""
        found: list[Finding] = []
        seen, call, depth = self._seen, self._calls_seen, self._depth
        arrays = _leaves(whole, frozen)
        slots = self._seen_slots.get(agent, 0)
        if slots < len(arrays):  # SEEN_PER_AGENT observations of it: that many arrays each
            self._seen_limit += SEEN_PER_AGENT * (len(arrays) - slots)
            self._seen_slots[agent] = len(arrays)
        for path, raw, copy in arrays:
            before = seen.pop(id(raw), None)
            if before is not None:
                self._seen_bytes -= before[4]
                if before[0] is raw and call - before[2] > depth and not _unchanged(raw, before[1]):
                    ago = call - before[2]
                    found.append(_rewritten(before[3], ago, "", again=True, path=before[5]))
            held = _held_bytes(raw)
            seen[id(raw)] = (raw, copy, call, agent, held, path)
            self._seen_bytes += held
        return found


SEEN_PER_AGENT = 64
"""Of how many observations per agent :class:`WindowedIntegrityProbe` remembers the arrays
returned this episode past its window (the latest: a plain array each, or as many arrays as
the agent's largest dict, tuple or list observation had)."""
SEEN_BYTES = 32 << 20
"""At most this many bytes of remembered arrays and their copies (observations of a few MB,
as images are, are remembered fewer, the window still compares them)."""
SEEN_LEAVES = 64
"""At most this many arrays of one dict, tuple or list observation are remembered (the first
ones found, breadth first: :func:`_leaves`); the window still compares the whole observation."""
SEEN_NESTING = 8
"""Arrays nested deeper than this many dicts, tuples and lists in an observation are not
remembered."""

_WHOLE: tuple[Any, ...] = ()
"""The path of an array that is the observation itself."""


def _leaves(whole: Any, copy: Any = UNPAIRED) -> list[tuple[tuple[Any, ...], Any, Any]]:
    """The arrays the probe remembers of a dict, tuple or list observation, each ``(path,
    array, copy)``: :func:`~marlspec.contracts.nested.nested_arrays` within :data:`SEEN_LEAVES`
    and :data:`SEEN_NESTING` (``copy`` the observation's frozen copy, or ``UNPAIRED``)."""
    return nested_arrays(whole, copy, most=SEEN_LEAVES, deepest=SEEN_NESTING)


def _where(path: tuple[Any, ...]) -> str:
    """Where an array is in an observation: ``obs['image']``, ``obs[0]``."""
    return "obs" + "".join(f"[{brief(key, 40)}]" for key in path)


def _held_bytes(raw: Any) -> int:
    """The memory remembering ``raw`` holds: its copy, and the array that owns its memory (a
    view of a 4 MB array holds all 4 MB: counting the view's own bytes let 64 views per agent
    keep gigabytes alive)."""
    root = raw
    while isinstance(root.base, _ndarray):
        root = root.base
    return int(raw.nbytes + root.nbytes)


def _unchanged(raw: Any, copy: Any) -> bool:
    """Whether ``raw`` still equals ``copy`` (a plain array's bytes, inline; else
    :func:`values_equal`)."""
    return (
        type(raw) is _ndarray
        and type(copy) is _ndarray
        and ((dtype := raw.dtype) is copy.dtype or dtype == copy.dtype)
        and raw.shape == copy.shape
        and raw.tobytes() == copy.tobytes()
    ) or bool(values_equal(raw, copy))


def _rewritten(
    agent: Any, ago: int, during: str, *, again: bool = False, path: tuple[Any, ...] = _WHOLE
) -> Finding:
    """The TC-7 finding for the observation of ``agent`` returned ``ago`` calls earlier (for
    the array at ``path`` in it, when it is not the observation itself)."""
    when = "one call" if ago == 1 else f"{ago} calls"
    how = (
        ": it returned that very array again at this call, holding other values (a ring of "
        "reused buffers)"
        if again
        else f"{during} (a reused buffer)"
    )
    where = f" (the array at {_where(path)})" if path else ""
    return Finding(
        "TC-7",
        f"the env changed the observation of {agent!r}{where} it returned {when} earlier{how}; "
        f"return a fresh array ({_where(path)}.copy()) each step",
        agent=str(agent),
    )


def _rewritten_by_reset(
    outcomes: Iterable[tuple[int, Iterable[tuple[Any, Any, Any]]]], reported: set[tuple[str, int]]
) -> list[Finding]:
    """TC-7 at a reset: each kept ``(agent, raw, copy)`` of ``outcomes`` (``(calls ago,
    entries)``) that no longer equals its copy, each array reported once per agent (its
    key added to ``reported``)."""
    found: list[Finding] = []
    for ago, kept in outcomes:
        for agent, raw, copy in kept:
            key = (str(agent), id(raw))
            if key in reported or _unchanged(raw, copy):
                continue
            reported.add(key)
            found.append(_rewritten(agent, ago, ", in reset()"))
    return found


def _state(action: Any) -> Any:
    """What :func:`_same_state` compares ``action`` with later: a plain array's dtype, shape and
    bytes, any other value's frozen copy."""
    if type(action) is _ndarray:
        return (action.dtype, action.shape, action.tobytes())
    return _Frozen(freeze(action))


class _Frozen(NamedTuple):
    """The state of an action that is not a plain array: its frozen copy."""

    copy: Any


def _same_state(action: Any, state: Any) -> bool:
    if type(state) is tuple:  # a plain array's (dtype, shape, bytes)
        return (
            type(action) is _ndarray
            and action.tobytes() == state[2]
            and action.shape == state[1]
            and (action.dtype is state[0] or action.dtype == state[0])
        )
    return bool(values_equal(action, state.copy))


def _shown(state: Any) -> Any:
    """The value a state was taken from (for a finding's message)."""
    if type(state) is tuple:
        return np.frombuffer(state[2], dtype=state[0]).reshape(state[1])
    return state.copy


def _changed_earlier(
    older: Iterable[list[tuple[Any, Any, Any]]],
) -> tuple[list[Finding], list[Any]]:
    """TC-7 for the outcomes before the previous one (:class:`WindowedIntegrityProbe`), and the
    raw objects found changed."""
    found: list[Finding] = []
    changed: list[Any] = []
    for calls, kept in enumerate(older, start=2):
        unchanged = []
        for entry in kept:
            agent, raw, copy = entry
            if values_equal(raw, copy):
                unchanged.append(entry)
            else:  # reported once: not compared again
                changed.append(raw)
                found.append(
                    Finding(
                        "TC-7",
                        f"the env changed the observation of {agent!r} it returned {calls} "
                        "calls earlier (a reused buffer); return a fresh array (obs.copy()) "
                        "each step",
                        agent=str(agent),
                    )
                )
        kept[:] = unchanged
    return found, changed


_SCALAR_ACTIONS = frozenset({int, float, bool, np.int64, np.int32, np.float64, np.float32})
"""Action types that are immutable and whose ``==`` is :func:`values_equal` (TC-6 fast path)."""


def _action_findings(sent: Mapping[Any, Any], copy: Mapping[Any, Any]) -> list[Finding]:
    """TC-6: how the env changed the joint action it was handed."""
    found: list[Finding] = []
    if sent.keys() != copy.keys():
        found.append(
            Finding(
                "TC-6",
                f"the env changed the keys of the joint action it was given: sent "
                f"{sorted(map(str, copy))}, found {sorted(map(str, sent))} after step(); "
                "copy the dict before editing it",
            )
        )
    else:
        for agent in copy:
            if not values_equal(sent[agent], copy[agent]):
                found.append(
                    Finding(
                        "TC-6",
                        f"the env mutated the action of {agent!r} in place during "
                        f"step(): was {brief(copy[agent])}, now {brief(sent[agent])}",
                        agent=str(agent),
                    )
                )
    return found
