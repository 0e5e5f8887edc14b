"""The wrapper around the agent under test, and the env that exercises its ``on_exception``.

:class:`Probe` stands in for the agent in the trainer: it reports each agent call to the parent
before making it (so the parent can bound it), times ``get_action`` and the step hooks (on the
:class:`~.clock.Clock` bound before the agent's code is imported), and checks
what only a wrapper sees (AG-1 masks, SP-4 before the env sees an action, AG-5 after each flush,
AG-2 for a space it was handed and changed, through :class:`SpaceWatch`, and for observations,
infos and records it changed in place: each is compared with the probe's own copy after the call).
:class:`FaultyAdapter` raises one :class:`ScheduledFault` so that every agent gets an exception.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces as gym_spaces

from marlspec._clock import Clock
from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding
from marlspec.checks.spaces import describe_mismatch
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.events import Event
from marlspec.contracts.frozen import ReadOnlyDict, freeze
from marlspec.envs.base import AdapterBase
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback, hook_of

from .actions import action_mask

__all__ = ["FaultyAdapter", "Probe", "ScheduledFault", "SpaceWatch", "kept_answer"]

_MAX_PER_CLAUSE = 100
"""Findings the probe keeps per clause and env (like ``FindingLog``)."""


def _space_state(value: Any, depth: int = 0) -> Any:
    """What a space is, as plain values: its attributes, sub-spaces included, arrays copied.

    The random generator is left out: sampling from a space it was handed is what an agent may
    do. Values that are not spaces, mappings, sequences or arrays stand for themselves.
    """
    if depth > 8:
        return value
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, Mapping):
        return {k: _space_state(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return tuple(_space_state(v, depth + 1) for v in value)
    attributes = getattr(value, "__dict__", None)
    if isinstance(value, gym_spaces.Space) and isinstance(attributes, dict):
        return (
            type(value),
            {k: _space_state(v, depth + 1) for k, v in attributes.items() if k != "_np_random"},
        )
    return value


_INPUT_FIELDS = {
    "observations": "observation",
    "next_observations": "next observation",
    "infos": "info",
    "state": "state",
    "next_state": "next state",
}
"""The fields of an ``ActionRequest`` or a hook's record that carry what the env gave, per id
where they are mappings (the singular names the entry of one id): copied before each call and
compared after it (AG-2)."""


def _snapshot(value: Any, depth: int = 0) -> Any:
    """The probe's own copy of an input handed to the agent: arrays copied, mappings and
    sequences rebuilt, anything else (an immutable scalar, mostly) kept as it is.

    Not ``copy.deepcopy``: a ``ReadOnlyDict`` deep-copies to itself, and the guards it copies are
    what an agent can go around (``dict.__setitem__``, ``ndarray.setflags(write=True)``).
    """
    kind = type(value)
    if kind is np.ndarray and not value.dtype.hasobject:  # the common cases first: no ABC check
        return value.copy()
    if kind is dict or kind is ReadOnlyDict:
        return {k: _snapshot(v, depth + 1) for k, v in value.items()} if depth <= 8 else value
    if depth > 8:
        return value
    if isinstance(value, np.ndarray):
        if not value.dtype.hasobject:
            return value.copy()
        out = np.empty(value.shape, dtype=value.dtype)
        flat = out.reshape(-1)  # a view of the new (contiguous) array
        for index, item in enumerate(value.flat):
            flat[index] = _snapshot(item, depth + 1)
        return out
    if isinstance(value, Mapping):
        return {k: _snapshot(v, depth + 1) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return tuple(_snapshot(v, depth + 1) for v in value)
    return value


def _entry(copied: Any, key: Any) -> Any:
    """The entry of ``key`` in a copied mapping (``None`` when there is none)."""
    return copied.get(key) if isinstance(copied, dict) else None


def _same(before: Any, now: Any) -> bool:
    try:
        return values_equal(before, now)
    except Exception:  # not comparable (an exotic value's ==): not judged as a change
        return True


class _Handed:
    """What a record handed to the agent holds before the call: each field's object (a field
    replaced, ``object.__setattr__`` on the frozen record, is a change) and a copy of each input
    field (:data:`_INPUT_FIELDS`; a write into one is a change)."""

    __slots__ = ("copies", "fields", "record")

    def __init__(self, record: Any) -> None:
        self.record = record
        self.fields: tuple[tuple[str, Any], ...] = (
            tuple((f.name, getattr(record, f.name)) for f in dataclasses.fields(record))
            if dataclasses.is_dataclass(record)
            else ()
        )
        self.copies = {
            name: (value, _snapshot(value))
            for name, value in self.fields
            if name in _INPUT_FIELDS and value is not None
        }

    def copy_of(self, name: str) -> Any:
        """The probe's copy of the input field ``name`` (``None`` when absent)."""
        entry = self.copies.get(name)
        return None if entry is None else entry[1]

    def changes(self) -> list[str]:
        """What the agent changed since: fields replaced, inputs (per id) written into."""
        found = [
            f"the {name} field of the {type(self.record).__name__}"
            for name, value in self.fields
            if getattr(self.record, name, None) is not value
        ]
        for name, (value, before) in self.copies.items():
            if not isinstance(before, dict) or not isinstance(value, Mapping):
                if not _same(before, value):
                    found.append(f"the {_INPUT_FIELDS[name]}")
                continue
            if set(before) != set(value.keys()):
                found.append(f"the {name} mapping (ids added or removed)")
            found += [
                f"the {_INPUT_FIELDS[name]} of {key!r}"
                for key, item in before.items()
                if key in value and not _same(item, value[key])
            ]
        return found


def _materialized(answer: dict[Any, Any]) -> dict[Any, Any]:
    """``answer`` with every action that converts itself to an array (``__array__``: a torch
    tensor, a lazy value) converted once, here, inside the timed call: its work is the agent's
    time (AG-3), and the env gets the very array SP-4 checks, not an object that may read
    otherwise the next time. ``answer`` itself when there is none."""
    converted = None
    for key, value in answer.items():
        if not isinstance(value, np.ndarray) and hasattr(type(value), "__array__"):
            if converted is None:
                converted = dict(answer)
            converted[key] = np.asarray(value)
    return answer if converted is None else converted


def kept_answer(answer: Mapping[Any, Any]) -> dict[Any, Any]:
    """A frozen copy of an answer, kept for the determinism and reload comparisons (a value
    that cannot be frozen is kept as it is)."""
    kept = {}
    for key, value in answer.items():
        try:
            kept[key] = freeze(value)
        except Exception:
            kept[key] = value
    return kept


class SpaceWatch:
    """AG-2 for spaces: remembers each space handed to the agent and reports the first change.

    The agent gets its own copies of the env's spaces (the trainer's ``ActionRequest`` and
    ``TrainStart``, the check's ``EnvSpec`` for the factory), so a change cannot reach the env or
    SP-4, which checks against the env's own spaces; this reports that the agent made one.
    """

    def __init__(self, env: str) -> None:
        self.env = env
        self._watched: dict[int, tuple[str, Any, Any]] = {}

    def add(self, label: str, space: Any) -> None:
        """Watch ``space`` from now on (once per object; not when its state is not comparable)."""
        if id(space) in self._watched:
            return
        try:
            state = _space_state(space)
            comparable = values_equal(state, _space_state(space))
        except Exception:  # an exotic space whose attributes cannot be read or compared
            comparable = False
        if comparable:
            self._watched[id(space)] = (label, space, state)

    def add_spec(self, where: str, spec: EnvSpec) -> None:
        """Watch every space of ``spec`` (``where`` says how the agent got it)."""
        for name, mapping in (
            ("observation", spec.observation_spaces),
            ("action", spec.action_spaces),
        ):
            for agent, space in mapping.items():
                self.add(f"the {name} space of {agent!r} {where}", space)
        if spec.state_space is not None:
            self.add(f"the state space {where}", spec.state_space)

    def changes(self, call: str, episode: int | None, step: int | None) -> list[Finding]:
        """AG-2 for each watched space that changed since it was handed (each reported once)."""
        found = []
        for key, (label, space, state) in list(self._watched.items()):
            try:
                same = values_equal(state, _space_state(space))
            except Exception:
                same = False
            if not same:
                del self._watched[key]
                found.append(
                    Finding(
                        "AG-2",
                        f"[{self.env}] the agent changed {label} (now {space!r}) by the end of "
                        f"{call}; the spaces it is given are not its own: copy one to change it",
                        episode,
                        step,
                    )
                )
        return found


def _forwarding(event: Event) -> Callable[..., None]:
    """The probe's hook for ``event``: report, time and forward it (see ``Probe._call``).

    ``Callable[..., None]``: it stands in for each ``Callback`` hook, whose signatures differ only
    in the record type of ``data``.
    """

    def hook(self: Probe, data: Any) -> None:
        self._call(event, data)

    hook.__name__ = event.value
    hook.__qualname__ = f"Probe.{event.value}"
    hook.__doc__ = f"Report, time and forward ``{event.value}`` to the agent."
    return hook


class Probe(Callback):
    """Wraps the agent: reports each call to the parent, times it, checks masks and flushes."""

    def __init__(
        self,
        agent: Any,
        notify: Callable[[tuple[Any, ...]], None],
        env: str,
        action_spaces: Mapping[Any, Any] | None = None,
        watch: SpaceWatch | None = None,
    ) -> None:
        self.agent = agent
        self.notify = notify
        self.env = env
        self.action_spaces: Mapping[Any, Any] = action_spaces or {}
        """The env's own action spaces, never handed to the agent: SP-4 checks against them."""
        self.watch = watch if watch is not None else SpaceWatch(env)
        self.findings: list[Finding] = []
        self.act_s: list[float] = []
        self.hook_s: list[float] = []
        self._since_act = 0.0
        self.requests: list[ActionRequest] = []
        self.actions: list[tuple[int, int, Any]] = []
        """Every answer of ``get_action``, in order: (episode, step, the answer; a copy of a
        dict, else the object itself, which the trainer reports: TC-1)."""
        self.masks_seen = False
        self.flushes_checked = 0
        self.exceptions_seen = 0
        self.raised: list[tuple[str, int | None, int | None, BaseException, int]] = []
        """What the agent raised: (call, episode, step, exception, how many answers came
        before it in ``actions``), reported or not."""
        self._hooks = {e: hook_of(agent, e) for e in Event}

    def _finding(
        self,
        clause: str,
        message: str,
        episode: int | None = None,
        step: int | None = None,
        agent: str | None = None,
    ) -> None:
        if sum(f.clause == clause for f in self.findings) < _MAX_PER_CLAUSE:
            self.findings.append(Finding(clause, f"[{self.env}] {message}", episode, step, agent))

    def _watch_changes(self, call: str, episode: int | None, step: int | None) -> None:
        for finding in self.watch.changes(call, episode, step):
            if sum(f.clause == "AG-2" for f in self.findings) < _MAX_PER_CLAUSE:
                self.findings.append(finding)

    def _input_changes(
        self, handed: _Handed, call: str, episode: int | None, step: int | None
    ) -> None:
        """AG-2 for what the agent changed in the record it was handed (one finding a call)."""
        changed = handed.changes()
        if changed:
            shown = ", ".join(changed[:4]) + (
                f" and {len(changed) - 4} more" if len(changed) > 4 else ""
            )
            self._finding(
                "AG-2",
                f"the agent changed {shown} it was handed, in {call}, past the read-only "
                "guards; the same objects are held by the trainer, its records and the other "
                "agents: copy an input to change it",
                episode,
                step,
            )

    def get_action(self, request: ActionRequest) -> Any:
        # The probe's own view of the request, taken before the agent sees it: the agent may
        # write into what it is handed (an array made writeable again, dict.__setitem__ on a
        # ReadOnlyDict) or replace the frozen request's fields (object.__setattr__), and the
        # checks below must judge what the trainer asked, not what the agent left behind.
        handed = _Handed(request)
        episode, step, agents = request.episode, request.step, tuple(request.agents)
        handed_spaces = request.action_spaces
        observations, infos = handed.copy_of("observations"), handed.copy_of("infos")
        own = {a: self.action_spaces.get(a) for a in agents}  # the env's (a mask's judge)
        masks = {
            a: action_mask(
                _entry(observations, a),
                _entry(infos, a),
                own[a] if own[a] is not None else handed_spaces.get(a),
            )
            for a in agents
        }
        self.notify(("call", "get_action", episode, step))
        for agent_id in agents:
            self.watch.add(
                f"the action space of {agent_id!r} handed by the trainer", handed_spaces[agent_id]
            )
        if self._since_act:
            self.hook_s.append(self._since_act)
            self._since_act = 0.0
        start = Clock.now()
        try:
            answer = self.agent.get_action(request)
            if isinstance(answer, Mapping) and type(answer) is not dict:
                # Read once, inside the timed call, and return that very dict: a Mapping that
                # computes on its first read spends the agent's time (AG-3), and one whose
                # values change from read to read would have the env get other actions than
                # those SP-4 and AG-1 checked (the trainer copies a Mapping into a dict).
                answer = dict(answer)
            if type(answer) is dict:
                answer = _materialized(answer)
        except BaseException as err:
            self.raised.append(("get_action", episode, step, err, len(self.actions)))
            raise
        finally:
            self.act_s.append(Clock.now() - start)
            self.notify(("done",))
            self._watch_changes("get_action", episode, step)
            self._input_changes(handed, "get_action", episode, step)
        if episode >= 1 or len(self.requests) < 256:
            self.requests.append(request)
        # every answer, a wrong one too (TC-1): the determinism runs compare them all (AG-7)
        # frozen now: an agent that hands out its own buffer and rewrites it later would make
        # every stored action its last value (and the determinism runs compare equal)
        kept = kept_answer(answer) if isinstance(answer, dict) else answer
        self.actions.append((episode, step, kept))
        if not isinstance(answer, dict):
            return answer  # not a mapping: the trainer reports it (TC-1)
        for agent_id in agents:
            space = self.action_spaces.get(agent_id)
            if space is None:
                space = handed_spaces[agent_id]
            if agent_id not in answer or not self._in_space(space, agent_id, answer, episode, step):
                continue
            mask = masks[agent_id]
            if not isinstance(mask, np.ndarray) or not hasattr(space, "n"):
                continue
            self.masks_seen = True
            try:
                index = int(answer[agent_id]) - int(getattr(space, "start", 0))
                allowed = 0 <= index < len(mask) and bool(mask[index])
            except (TypeError, ValueError):
                continue  # not an index
            if not allowed:
                self._finding(
                    "AG-1",
                    f"chose {answer[agent_id]!r} for {agent_id!r}, which its action_mask forbids",
                    episode,
                    step,
                    str(agent_id),
                )
        return answer

    def _in_space(
        self,
        space: Any,
        agent_id: Any,
        answer: Mapping[Any, Any],
        episode: int | None,
        step: int | None,
    ) -> bool:
        """SP-4, checked here, before the env sees the action (an env may raise on it), against
        the env's own space (the agent's copy may have been changed: AG-2)."""
        try:
            action = freeze(answer[agent_id])
        except Exception:
            return False  # cannot be frozen: the trainer reports it (EXC-2)
        try:
            inside = bool(space.contains(action))
        except Exception:
            inside = False
        if not inside:
            self._finding(
                "SP-4",
                f"the agent's action for {agent_id!r} is {describe_mismatch(space, action)}",
                episode,
                step,
                str(agent_id),
            )
        return inside

    def _call(self, event: Event, data: Any) -> None:
        hook = self._hooks[event]
        if hook is None:
            return
        if event is Event.TRAIN_START:
            self.watch.add_spec("handed by the trainer", data.env)
        episode, step = data.episode, data.step
        handed = _Handed(data)  # before the call, like get_action's request
        self.notify(("call", event.value, episode, step))
        start = Clock.now()
        try:
            hook(data)  # type: ignore[operator]
        except BaseException as err:
            self.raised.append((event.value, episode, step, err, len(self.actions)))
            raise
        finally:
            spent = Clock.now() - start
            self.notify(("done",))
            if event in (Event.BEFORE_STEP, Event.AFTER_STEP):
                self._since_act += spent
            self._watch_changes(event.value, episode, step)
            self._input_changes(handed, event.value, episode, step)

    on_train_start = _forwarding(Event.TRAIN_START)
    on_episode_start = _forwarding(Event.EPISODE_START)
    on_reset = _forwarding(Event.RESET)
    before_step = _forwarding(Event.BEFORE_STEP)
    after_step = _forwarding(Event.AFTER_STEP)
    on_episode_end = _forwarding(Event.EPISODE_END)
    on_train_end = _forwarding(Event.TRAIN_END)

    def on_flush(self, data: Any) -> None:
        self._call(Event.FLUSH, data)
        self.notify(("call", "pending_work", data.episode, None))  # the agent's: it may hang
        pending = getattr(self.agent, "pending_work", None)
        left = pending() if callable(pending) else None
        self.notify(("done",))
        if callable(pending):
            self.flushes_checked += 1
            if left:
                self._finding(
                    "AG-5",
                    f"pending_work() is {left!r} right after on_flush returned; "
                    "wait for queued updates in on_flush",
                    data.episode,
                )

    def on_exception(self, data: Any) -> None:
        self.exceptions_seen += 1
        self._call(Event.EXCEPTION, data)


class ScheduledFault(RuntimeError):
    """The fault the agent check injects to exercise ``on_exception`` (recoverable)."""


class FaultyAdapter(AdapterBase):
    """An adapter that raises :class:`ScheduledFault` once, at step 2 of episode 1."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self._episode = -1
        self._step = 0
        self._fired = False

    @property
    def spec(self) -> Any:
        return self._inner.spec

    @property
    def raw(self) -> Any:
        return self._inner.raw

    def observation_space(self, agent: str) -> Any:
        return self._inner.observation_space(agent)

    def action_space(self, agent: str) -> Any:
        return self._inner.action_space(agent)

    def bind_log(self, log: Any) -> None:
        self._inner.bind_log(log)

    def reset(self, seed: int | None, options: Any) -> Any:
        self._episode += 1
        self._step = 0
        return self._inner.reset(seed, options)

    def step(self, actions: Any, frozen: Any = None) -> Any:
        self._step += 1
        if self._episode == 1 and self._step == 3 and not self._fired:
            self._fired = True
            raise ScheduledFault("fault injected by marlspec check-agent to exercise on_exception")
        return self._inner.step(actions, frozen)

    def close(self) -> None:
        self._inner.close()
