"""The wrapper around the agent under test, and the env that exercises its ``on_exception``.

:class:`Probe` stands in for the agent in the trainer: it reports each agent call to the parent
before making it (so the parent can bound it), times ``get_action`` and the step hooks, and checks
what only a wrapper sees (AG-1 masks, SP-4 before the env sees an action, AG-5 after each flush).
:class:`FaultyAdapter` raises one :class:`ScheduledFault` so that every agent gets an exception.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from marlspec.checks.findings import Finding
from marlspec.checks.spaces import describe_mismatch
from marlspec.contracts.events import Event
from marlspec.contracts.frozen import freeze
from marlspec.envs.base import AdapterBase
from marlspec.trainer.agent import ActionRequest
from marlspec.trainer.hooks import Callback, hook_of

from .actions import action_mask

__all__ = ["FaultyAdapter", "Probe", "ScheduledFault"]

_MAX_PER_CLAUSE = 100
"""Findings the probe keeps per clause and env (like ``FindingLog``)."""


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

    def __init__(self, agent: Any, notify: Callable[[tuple[Any, ...]], None], env: str) -> None:
        self.agent = agent
        self.notify = notify
        self.env = env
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

    def get_action(self, request: ActionRequest) -> Any:
        self.notify(("call", "get_action", request.episode, request.step))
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
        if request.episode >= 1 or len(self.requests) < 256:
            self.requests.append(request)
        if isinstance(answer, Mapping):
            self.actions.append((request.episode, request.step, dict(answer)))
            for agent_id in request.agents:
                space = request.action_spaces[agent_id]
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
        """SP-4, checked here, before the env sees the action (an env may raise on it)."""
        space = request.action_spaces[agent_id]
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

    def step(self, actions: Any) -> Any:
        self._step += 1
        if self._episode == 1 and self._step == 3 and not self._fired:
            self._fired = True
            raise ScheduledFault("fault injected by marlspec check-agent to exercise on_exception")
        return self._inner.step(actions)

    def close(self) -> None:
        self._inner.close()
