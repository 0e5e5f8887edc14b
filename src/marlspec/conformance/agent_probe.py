"""The wrapper around the agent under test, and the env that exercises its ``on_exception``.

:class:`Probe` stands in for the agent in the trainer: it reports each agent call to the parent
before making it (so the parent can bound it), times ``get_action`` and the step hooks, and checks
what only a wrapper sees (AG-1 masks, SP-4 before the env sees an action, AG-5 after each flush,
AG-2 for a space it was handed and changed, through :class:`SpaceWatch`).
:class:`FaultyAdapter` raises one :class:`ScheduledFault` so that every agent gets an exception.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces as gym_spaces

from marlspec.checks.compare import values_equal
from marlspec.checks.findings import Finding
from marlspec.checks.spaces import describe_mismatch
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.events import Event
from marlspec.contracts.frozen import freeze
from marlspec.envs.base import AdapterBase
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback, hook_of

from .actions import action_mask

__all__ = ["FaultyAdapter", "Probe", "ScheduledFault", "SpaceWatch"]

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
        self.actions: list[tuple[int, int, dict[str, Any]]] = []
        self.masks_seen = False
        self.flushes_checked = 0
        self.exceptions_seen = 0
        self.raised: list[tuple[str, int | None, int | None, BaseException]] = []
        """What the agent raised: (call, episode, step, exception), reported or not."""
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

    def _space(self, request: ActionRequest, agent_id: Any) -> Any:
        """The env's own action space of ``agent_id`` (the request's copy when unknown)."""
        space = self.action_spaces.get(agent_id)
        return request.action_spaces[agent_id] if space is None else space

    def _watch_changes(self, call: str, episode: int | None, step: int | None) -> None:
        for finding in self.watch.changes(call, episode, step):
            if sum(f.clause == "AG-2" for f in self.findings) < _MAX_PER_CLAUSE:
                self.findings.append(finding)

    def get_action(self, request: ActionRequest) -> Any:
        self.notify(("call", "get_action", request.episode, request.step))
        for agent_id in request.agents:
            self.watch.add(
                f"the action space of {agent_id!r} handed by the trainer",
                request.action_spaces[agent_id],
            )
        if self._since_act:
            self.hook_s.append(self._since_act)
            self._since_act = 0.0
        start = time.perf_counter()
        try:
            answer = self.agent.get_action(request)
        except BaseException as err:
            self.raised.append(("get_action", request.episode, request.step, err))
            raise
        finally:
            self.act_s.append(time.perf_counter() - start)
            self.notify(("done",))
            self._watch_changes("get_action", request.episode, request.step)
        if request.episode >= 1 or len(self.requests) < 256:
            self.requests.append(request)
        if isinstance(answer, Mapping):
            self.actions.append((request.episode, request.step, dict(answer)))
            for agent_id in request.agents:
                space = self._space(request, agent_id)
                if agent_id not in answer or not self._in_space(request, agent_id, answer):
                    continue
                mask = action_mask(request.observations[agent_id], request.infos.get(agent_id, {}))
                if mask is None or not hasattr(space, "n"):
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
                        f"chose {answer[agent_id]!r} for {agent_id!r}, which "
                        "its action_mask forbids",
                        request.episode,
                        request.step,
                        str(agent_id),
                    )
        return answer

    def _in_space(self, request: ActionRequest, agent_id: Any, answer: Mapping[Any, Any]) -> bool:
        """SP-4, checked here, before the env sees the action (an env may raise on it), against
        the env's own space (the agent's copy may have been changed: AG-2)."""
        space = self._space(request, agent_id)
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
                request.episode,
                request.step,
                str(agent_id),
            )
        return inside

    def _call(self, event: Event, data: Any) -> None:
        hook = self._hooks[event]
        if hook is None:
            return
        if event is Event.TRAIN_START:
            self.watch.add_spec("handed by the trainer", data.env)
        self.notify(("call", event.value, data.episode, data.step))
        start = time.perf_counter()
        try:
            hook(data)  # type: ignore[operator]
        except BaseException as err:
            self.raised.append((event.value, data.episode, data.step, err))
            raise
        finally:
            spent = time.perf_counter() - start
            self.notify(("done",))
            if event in (Event.BEFORE_STEP, Event.AFTER_STEP):
                self._since_act += spent
            self._watch_changes(event.value, data.episode, data.step)

    on_train_start = _forwarding(Event.TRAIN_START)
    on_episode_start = _forwarding(Event.EPISODE_START)
    on_reset = _forwarding(Event.RESET)
    before_step = _forwarding(Event.BEFORE_STEP)
    after_step = _forwarding(Event.AFTER_STEP)
    on_episode_end = _forwarding(Event.EPISODE_END)
    on_train_end = _forwarding(Event.TRAIN_END)

    def on_flush(self, data: Any) -> None:
        self._call(Event.FLUSH, data)
        pending = getattr(self.agent, "pending_work", None)
        if callable(pending):
            self.flushes_checked += 1
            left = pending()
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
