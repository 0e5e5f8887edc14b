"""Connector mutants with known timeout bugs: what ``marlspec check --faults`` must catch.

Each is :func:`~marlspec.ros.demo_env` (the built-in sim, 3 robots at 20 Hz) with one bug
planted in the connector, a small subclass of :class:`~marlspec.ros.Ros2ParallelEnv` or of its
:class:`~marlspec.ros.board.CommitBoard`. Without faults each behaves like the correct connector
most of the time; under the fault named below it breaks its clause::

    marlspec check marlspec.ros.mutants:newest_env --faults quick       # ROS-1 (stall)
    marlspec check marlspec.ros.mutants:unbounded_env --faults quick    # TO-1 (stall, crash)
    marlspec check marlspec.ros.mutants:duplicates_env --faults quick   # ROS-1 (duplicate)
    marlspec check marlspec.ros.mutants:leaky_env --faults quick        # ROS-6 (stall)
    marlspec check marlspec.ros.mutants:prereset_env --faults quick     # ROS-1 (delay)
    marlspec check marlspec.ros.mutants:closeleak_env --faults quick    # ROS-6 (after close)

:data:`MUTANTS` maps each factory's name to the clause and the fault kind that catch it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from marlspec.contracts.records import AgentId

from .board import CommitBoard
from .demo import DEMO_MAX_STEPS, DEMO_SIM, embedded_env
from .env import Ros2ParallelEnv
from .errors import CommitTimeout
from .task import Sample

__all__ = [
    "MUTANTS",
    "closeleak_env",
    "duplicates_env",
    "leaky_env",
    "newest_env",
    "prereset_env",
    "unbounded_env",
]

_FOREVER_S = 3600.0
_LEAK_S = 120.0


class _NewestBoard(CommitBoard):
    """Bug: when the bound runs out, the newest message of each robot is the response,
    whatever its commit (a stale observation instead of a timeout)."""

    def wait(
        self, agents: Iterable[AgentId], timeout: float, **kwargs: Any
    ) -> dict[AgentId, Sample] | None:
        wanted = tuple(agents)
        got = super().wait(wanted, timeout, **kwargs)
        if got is not None:
            return got
        latest = self.latest()
        return {a: latest[a] for a in wanted} if all(a in latest for a in wanted) else None


class _UnboundedBoard(CommitBoard):
    """Bug: the wait has no bound (``step_timeout`` is ignored)."""

    def wait(
        self, agents: Iterable[AgentId], timeout: float, **kwargs: Any
    ) -> dict[AgentId, Sample] | None:
        return super().wait(agents, _FOREVER_S, **kwargs)


class _DuplicatesBoard(CommitBoard):
    """Bug: a message repeating the robot's newest commit (a duplicate) counts as a fresh
    one: the step that follows takes it as its response."""

    def __init__(self, agents: Iterable[AgentId]) -> None:
        super().__init__(agents)
        self._repeated: set[AgentId] = set()

    def offer(self, agent: AgentId, sample: Sample) -> None:
        with self._cond:  # a reentrant lock: the board's own offer takes it again
            last = self._latest.get(agent)
            super().offer(agent, sample)
            if last is None or sample.commit != last.commit:
                return
            if self._target is not None and agent not in self._response:
                self._response[agent] = sample
                self._cond.notify_all()
            else:
                self._repeated.add(agent)

    def _arm(self, target: int) -> None:
        super()._arm(target)
        for agent in self._repeated:
            if agent in self._latest:
                self._response[agent] = self._latest[agent]
        self._repeated.clear()


class _PreresetBoard(CommitBoard):
    """Bug: the reset's commit is ignored: the first message after the reset's answer is the
    reset observation, also one that was in flight from before the reset."""

    def epoch(self, floor: int | None) -> None:
        super().epoch(None)


class _NewestEnv(Ros2ParallelEnv):
    _board_class = _NewestBoard


class _UnboundedEnv(Ros2ParallelEnv):
    _board_class = _UnboundedBoard


class _DuplicatesEnv(Ros2ParallelEnv):
    _board_class = _DuplicatesBoard


class _PreresetEnv(Ros2ParallelEnv):
    _board_class = _PreresetBoard


class _LeakyEnv(Ros2ParallelEnv):
    """Bug: each timeout (of a step or a reset) starts a thread waiting for the late reply,
    never stopped."""

    _late = threading.Event()

    def _leak(self) -> None:
        threading.Thread(
            target=self._late.wait, args=(_LEAK_S,), name="marlspec-mutant-late-reply", daemon=True
        ).start()

    def step(self, actions: Mapping[AgentId, Any]) -> Any:
        try:
            return super().step(actions)
        except CommitTimeout:
            self._leak()
            raise

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        try:
            return super().reset(seed, options)
        except CommitTimeout:
            self._leak()
            raise


class _CloseLeakEnv(Ros2ParallelEnv):
    """Bug: the thread that watches for late replies is started with the env and never
    stopped by ``close()``."""

    _late = threading.Event()

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        threading.Thread(
            target=self._late.wait, args=(_LEAK_S,), name="marlspec-mutant-watcher", daemon=True
        ).start()


def _demo(env_class: type[Ros2ParallelEnv]) -> Ros2ParallelEnv:
    return embedded_env(DEMO_SIM, max_steps=DEMO_MAX_STEPS, env_class=env_class)


def newest_env() -> Ros2ParallelEnv:
    """Takes the newest message whatever its commit when the step's bound runs out."""
    return _demo(_NewestEnv)


def unbounded_env() -> Ros2ParallelEnv:
    """Waits without bound for the step's commit."""
    return _demo(_UnboundedEnv)


def duplicates_env() -> Ros2ParallelEnv:
    """Keeps duplicated messages: a repeat of the newest commit is a fresh response."""
    return _demo(_DuplicatesEnv)


def leaky_env() -> Ros2ParallelEnv:
    """Leaks a thread per step timeout."""
    return _demo(_LeakyEnv)


def closeleak_env() -> Ros2ParallelEnv:
    """Leaves a thread running after ``close()``."""
    return _demo(_CloseLeakEnv)


def prereset_env() -> Ros2ParallelEnv:
    """Treats a late pre-reset message as the reset observation."""
    return _demo(_PreresetEnv)


MUTANTS: Mapping[str, tuple[Callable[[], Ros2ParallelEnv], str, str]] = {
    "newest_env": (newest_env, "ROS-1", "stall"),
    "unbounded_env": (unbounded_env, "TO-1", "stall"),
    "duplicates_env": (duplicates_env, "ROS-1", "duplicate"),
    "leaky_env": (leaky_env, "ROS-6", "stall"),
    "prereset_env": (prereset_env, "ROS-1", "delay"),
    "closeleak_env": (closeleak_env, "ROS-6", "duplicate"),
}
"""Each mutant's factory, the clause it breaks and the fault kind of ``--faults quick`` that
shows it."""
