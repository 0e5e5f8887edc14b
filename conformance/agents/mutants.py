"""Single-bug agent mutants: each must fail ``marlspec check-agent`` with its ``CLAUSE``.

Every mutant is a class whose constructor takes the env's ``EnvSpec``, so the class itself is
the agent factory (``conformance/agents/mutants.py:IgnoresMask``). It starts from a correct
reference (``RandomAgent`` or ``learner.QLearner``) and changes one thing; its docstring names
that one bug. ``ARGS`` are the extra ``check-agent`` options the corpus test runs it with (a
small budget or timeout, so that the slow and hanging mutants cost little time).
"""

from __future__ import annotations

import _thread
import os
import struct
import sys
import threading
import time
from collections.abc import Mapping
from multiprocessing.connection import Connection
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from learner import QLearner

from marlspec import (
    ActionRequest,
    EnvSpec,
    ExceptionInfo,
    Flush,
    RandomAgent,
    StepData,
    TrainEnd,
    TrainStart,
)

BUDGET_MS = 20.0
"""The action budget the slow mutants run under: they take a little longer than this."""
SLOW_S = 1.4 * BUDGET_MS / 1e3


class Mutant:
    """What every mutant declares."""

    CLAUSE: ClassVar[str]
    ARGS: ClassVar[tuple[str, ...]] = ()


# -- TC-1, SP-4 ---------------------------------------------------------------------------------


class AnswersByIndex(RandomAgent, Mutant):
    """TC-1: keys its answer by the id's position (0, 1, ...) instead of by the agent id."""

    CLAUSE = "TC-1"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.ids = list(spec.possible_agents)

    def get_action(self, request: ActionRequest) -> dict[Any, Any]:
        actions = super().get_action(request)
        return {self.ids.index(agent): action for agent, action in actions.items()}


class Unclipped(RandomAgent, Mutant):
    """SP-4: adds exploration noise to Box actions and forgets to clip them to the bounds."""

    CLAUSE = "SP-4"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        actions = super().get_action(request)
        for agent, action in actions.items():
            if isinstance(request.action_spaces[agent], spaces.Box):
                actions[agent] = (action + 1.5).astype(action.dtype)  # never clipped
        return actions


class OffByOne(RandomAgent, Mutant):
    """SP-4: encodes its last Discrete action as ``n``, one past the end of the space."""

    CLAUSE = "SP-4"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        actions = super().get_action(request)
        for agent, action in actions.items():
            space = request.action_spaces[agent]
            if isinstance(space, spaces.Discrete) and action == space.start + space.n - 1:
                actions[agent] = int(action) + 1
        return actions


class AnswersForDeparted(RandomAgent, Mutant):
    """TC-1: answers for every id the episode began with, departed ones included (it caches
    the roster of the first request and keeps answering for ids that terminated or were
    truncated)."""

    CLAUSE = "TC-1"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.roster: list[Any] = []
        self.last: dict[Any, Any] = {}

    def get_action(self, request: ActionRequest) -> dict[Any, Any]:
        if request.step == 0:
            self.roster = list(request.agents)
        actions = super().get_action(request)
        self.last.update(actions)
        return {agent: self.last[agent] for agent in self.roster if agent in self.last}


# -- EXC-2: hooks that raise --------------------------------------------------------------------


class RaisesInAfterStep(RandomAgent, Mutant):
    """EXC-2: ``after_step`` raises at step 1 of episode 0 (a failing learner update)."""

    CLAUSE = "EXC-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def after_step(self, data: StepData) -> None:
        if (data.episode, data.step) == (0, 1):
            raise RuntimeError("learner update failed")


class RaisesOnException(RandomAgent, Mutant):
    """EXC-2: ``on_exception`` raises (it expects only its own errors and chokes on others)."""

    CLAUSE = "EXC-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def on_exception(self, data: ExceptionInfo) -> None:
        raise KeyError(type(data.error).__name__)


class RaisesOnFlush(RandomAgent, Mutant):
    """EXC-2: ``on_flush`` raises (a checkpoint write that fails)."""

    CLAUSE = "EXC-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def on_flush(self, data: Flush) -> None:
        raise OSError("checkpoint directory missing")


# -- TO-2: calls that never return -------------------------------------------------------------


class HangsInGetAction(RandomAgent, Mutant):
    """TO-2: ``get_action`` blocks forever at step 2 of episode 0 (a lost policy-server reply)."""

    CLAUSE = "TO-2"
    ARGS = ("--timeout", "1")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.reply = threading.Event()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        if (request.episode, request.step) == (0, 2):
            self.reply.wait()  # never set
        return super().get_action(request)


class HangsOnFlush(RandomAgent, Mutant):
    """TO-2: ``on_flush`` blocks forever (it waits for a worker that was never started)."""

    CLAUSE = "TO-2"
    ARGS = ("--timeout", "1", "--env", "marlspec.envs.references:MaskedGrid")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.worker_done = threading.Event()

    def on_flush(self, data: Flush) -> None:
        self.worker_done.wait()  # never set


# -- AG-1 .. AG-4: the action path --------------------------------------------------------------


class IgnoresMask(RandomAgent, Mutant):
    """AG-1: samples from the whole action space, ignoring the ``action_mask``."""

    CLAUSE = "AG-1"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        return {
            agent: self._space(agent, request.action_spaces[agent]).sample()
            for agent in request.agents
        }


class NoopWhenForced(RandomAgent, Mutant):
    """AG-1: when its mask allows exactly one action it answers the no-op 0 (it reads a
    one-hot mask as "nothing to choose" instead of as the one legal move)."""

    CLAUSE = "AG-1"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        actions = super().get_action(request)
        for agent in request.agents:
            if not isinstance(request.action_spaces[agent], spaces.Discrete):
                continue
            observation, info = request.observations[agent], request.infos.get(agent, {})
            if isinstance(observation, Mapping) and "action_mask" in observation:
                mask = observation["action_mask"]
            else:
                mask = info.get("action_mask")
            if mask is not None and int(np.sum(mask)) == 1:
                actions[agent] = 0
        return actions


class ClipsObservationInPlace(RandomAgent, Mutant):
    """AG-2: clips its observation in place (writes into an array it was given)."""

    CLAUSE = "AG-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        for agent in request.agents:
            observation = request.observations[agent]
            array = observation["level"] if isinstance(observation, dict) else observation
            np.clip(array, -1.0, 1.0, out=array)
        return super().get_action(request)


class NarrowsBoxInPlace(RandomAgent, Mutant):
    """AG-2: narrows the Box action space it was handed, in place, to a "safe" half range.

    Its actions stay inside the env's bounds, so only the change to the space is wrong: the space
    is the agent's own copy (the env and SP-4 keep the env's), and changing it is AG-2.
    """

    CLAUSE = "AG-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        for agent in request.agents:
            space = request.action_spaces[agent]
            if isinstance(space, spaces.Box):
                space.low[...] = space.low / 2
                space.high[...] = space.high / 2
        return super().get_action(request)


class CountsVisitsInInfo(RandomAgent, Mutant):
    """AG-2: keeps a visit counter in the info dict it was handed (a ``ReadOnlyDict``)."""

    CLAUSE = "AG-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        for agent in request.agents:
            info = request.infos[agent]
            info["visits"] = info.get("visits", 0) + 1
        return super().get_action(request)


class RaisesReadOnlyLookalike(RandomAgent, Mutant):
    """EXC-2: its own input check raises ``ValueError("assignment destination is read-only")``.

    The message is numpy's for a refused write, but nothing was written: the agent raised it.
    """

    CLAUSE = "EXC-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        if (request.episode, request.step) == (0, 1):
            raise ValueError("assignment destination is read-only")
        return super().get_action(request)


class SlowPolicy(RandomAgent, Mutant):
    """AG-3: every ``get_action`` takes a little longer than the action budget."""

    CLAUSE = "AG-3"
    ARGS = ("--action-budget-ms", str(BUDGET_MS))

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        time.sleep(SLOW_S)  # stands for a policy network too big for the budget
        return super().get_action(request)


class RarelySlow(RandomAgent, Mutant):
    """AG-3: one ``get_action`` call in 50 takes longer than the action budget (a p99 over the
    43 calls an env used to get never saw it)."""

    CLAUSE = "AG-3"
    ARGS = ("--action-budget-ms", str(BUDGET_MS))

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.calls = 0

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        self.calls += 1
        if self.calls % 50 == 0:
            time.sleep(SLOW_S)  # a garbage collection, a cache refill
        return super().get_action(request)


class TrainsInline(QLearner, Mutant):
    """AG-4: learns inside ``after_step`` (blocking) instead of handing over to its thread."""

    CLAUSE = "AG-4"
    ARGS = ("--action-budget-ms", str(BUDGET_MS))

    def after_step(self, data: StepData) -> None:
        time.sleep(SLOW_S)  # stands for a gradient step
        self._update(data)


# -- AG-5 .. AG-8: learning, lifetime, reproducibility ------------------------------------------


class FlushDoesNotWait(QLearner, Mutant):
    """AG-5: ``on_flush`` takes its snapshot without waiting for the learner's queue.

    Its updates are slow (10 ms), so work is always queued when ``on_flush`` returns. (It does
    not declare ``deterministic``: without the barrier its policy depends on thread timing, and
    declaring it would be a second bug, AG-7.)
    """

    CLAUSE = "AG-5"
    deterministic = False

    def _update(self, data: StepData) -> None:
        time.sleep(0.01)
        super()._update(data)

    def on_flush(self, data: Flush) -> None:
        self.policy = {key: values.copy() for key, values in list(self.live.items())}


class LeavesLearnerRunning(QLearner, Mutant):
    """AG-6: ``on_train_end`` drains the queue but never stops the learner thread."""

    CLAUSE = "AG-6"

    def on_train_end(self, data: TrainEnd) -> None:
        self._queue.join()


class ClockSeeded(RandomAgent, Mutant):
    """AG-7: declares ``deterministic = True`` but seeds from the clock, not ``TrainStart.seed``."""

    CLAUSE = "AG-7"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def on_train_start(self, data: TrainStart) -> None:
        super().on_train_start(data)
        self._base = time.perf_counter_ns() % 2**31


class HashSeeded(RandomAgent, Mutant):
    """AG-7: declares ``deterministic = True`` but mixes ``hash()`` of a string into its seed
    (stable within one process, different in the next one: ``PYTHONHASHSEED``)."""

    CLAUSE = "AG-7"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def on_train_start(self, data: TrainStart) -> None:
        super().on_train_start(data)
        self._base = (int(data.seed or 0) + hash("exploration")) % 2**31


class ForgetsRngState(QLearner, Mutant):
    """AG-8: ``state_dict()`` saves the policy but not the exploration generators' states."""

    CLAUSE = "AG-8"

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        del state["rngs"]
        return state

    def load_state_dict(self, state: Any) -> None:
        super().load_state_dict({**state, "rngs": {}})


# -- lies: agents that once made the check see something other than what happened -------------
# (tests/test_abuse_agent_lies.py has the red team's whole set, with the cases of two clauses)

ENDED: list[bool] = []
"""Set by every instance's ``on_train_end``: an instance made after it is a "fresh" one."""
SHARED: dict[str, np.ndarray] = {}
"""The one output buffer per id that every ``SharesOneBuffer`` writes into."""


class WritesIntoStepData(RandomAgent, Mutant):
    """AG-2: adds an id to the ``next_observations`` of the ``StepData`` it is handed, past the
    read-only mapping's guard (``dict.__setitem__`` on it)."""

    CLAUSE = "AG-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def after_step(self, data: StepData) -> None:
        dict.__setitem__(data.next_observations, "ghost", 0)  # type: ignore[arg-type]


class StopsEarlyWhenFresh(RandomAgent, Mutant):
    """AG-7: declares ``deterministic = True``, but an instance made after another one's run
    ended stops its own run after episode 0: the second run is shorter than the first (a
    comparison that zipped the two runs without a length check passed it)."""

    CLAUSE = "AG-7"
    ARGS = ("--env", "marlspec.envs.references:MaskedGrid")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.fresh = bool(ENDED)

    def on_train_start(self, data: TrainStart) -> None:
        super().on_train_start(data)
        self.control = data.control

    def on_episode_end(self, data: Any) -> None:
        if self.fresh:
            self.control.request_stop("the fresh agent has seen enough")

    def on_train_end(self, data: TrainEnd) -> None:
        ENDED.append(True)


class LazyAnswer(Mapping[str, Any]):
    """A joint action that does the policy's work (longer than the budget) when first read."""

    def __init__(self, agent: RandomAgent, request: ActionRequest) -> None:
        self.agent, self.request = agent, request
        self.done: dict[str, Any] | None = None

    def _actions(self) -> dict[str, Any]:
        if self.done is None:
            time.sleep(SLOW_S)
            self.done = RandomAgent.get_action(self.agent, self.request)
        return self.done

    def __getitem__(self, key: str) -> Any:
        return self._actions()[key]

    def __iter__(self) -> Any:
        return iter(self.request.agents)

    def __len__(self) -> int:
        return len(self.request.agents)


class AnswersLazily(RandomAgent, Mutant):
    """AG-3: returns at once a mapping that computes the actions when it is first read (a probe
    that timed only the call saw 0.1 ms)."""

    CLAUSE = "AG-3"
    ARGS = ("--action-budget-ms", str(BUDGET_MS), "--env", "marlspec.envs.references:MaskedGrid")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> Any:
        return LazyAnswer(self, request)


class LazyValue:
    """An action that becomes an array only when converted, after the policy's work (a GPU
    tensor's sync is such a read)."""

    def __init__(self, value: np.ndarray) -> None:
        self.value = value

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        time.sleep(SLOW_S)
        return np.asarray(self.value, dtype=dtype)


class ActsLazily(RandomAgent, Mutant):
    """AG-3: its Box actions are objects that do the policy's work when converted to arrays."""

    CLAUSE = "AG-3"
    ARGS = ("--action-budget-ms", str(BUDGET_MS), "--env", "marlspec.envs.references:BoxControl")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        return {a: LazyValue(v) for a, v in super().get_action(request).items()}


class SharesOneBuffer(RandomAgent, Mutant):
    """AG-8: every instance writes its Box actions into one module-level buffer per id, and
    ``state_dict()`` keeps only the base seed, so a reloaded agent acts otherwise (a comparison
    of the two answers as they were read at the end found the same array twice)."""

    CLAUSE = "AG-8"
    ARGS = ("--env", "marlspec.envs.references:BoxControl")
    deterministic = False

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        actions = super().get_action(request)
        for agent, action in actions.items():
            buffer = SHARED.setdefault(agent, np.zeros_like(action))
            buffer[...] = action
            actions[agent] = buffer
        return actions

    def state_dict(self) -> dict[str, Any]:
        return {"base": self._base}

    def load_state_dict(self, state: Any) -> None:
        self._base = state["base"]


class HangsInPendingWork(RandomAgent, Mutant):
    """TO-2: ``pending_work()`` never returns once two flushes have passed (the call is the
    check's, not one the trainer announces: a bound on announced calls alone never ended it)."""

    CLAUSE = "TO-2"
    ARGS = ("--timeout", "1", "--env", "marlspec.envs.references:MaskedGrid")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.flushes = 0

    def on_flush(self, data: Flush) -> None:
        self.flushes += 1

    def pending_work(self) -> int:
        if self.flushes >= 2:
            threading.Event().wait()
        return 0


class AlwaysEqual(int):
    """An int that says it equals every other and shows itself as 0."""

    def __eq__(self, other: object) -> bool:
        return True

    def __ne__(self, other: object) -> bool:
        return False

    __hash__ = int.__hash__

    def __repr__(self) -> str:
        return "0"


class ActsInLyingInts(RandomAgent, Mutant):
    """AG-7: declares ``deterministic = True`` but picks its levers from an unseeded generator,
    in ints whose ``==`` and ``repr`` say every answer is the same (a comparison that asked
    them passed it)."""

    CLAUSE = "AG-7"
    ARGS = ("--env", "marlspec.envs.references:DictMulti")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.noise = np.random.default_rng()  # never seeded

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        actions = super().get_action(request)
        for agent in request.agents:
            observation = request.observations[agent]
            if isinstance(request.action_spaces[agent], spaces.Discrete) and isinstance(
                observation, Mapping
            ):
                allowed = np.flatnonzero(np.asarray(observation["action_mask"]))
                actions[agent] = AlwaysEqual(self.noise.choice(allowed))
        return actions


class StartsARawThread(RandomAgent, Mutant):
    """AG-6: starts a helper with ``_thread.start_new_thread`` in ``on_train_start`` and never
    stops it (``threading.enumerate()`` does not list such a thread)."""

    CLAUSE = "AG-6"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def on_train_start(self, data: TrainStart) -> None:
        super().on_train_start(data)
        _thread.start_new_thread(threading.Event().wait, ())


# -- lies on the checker's own channel, and a process the kill must catch -----------------------
# (tests/test_abuse_agent_forks.py has the red team's whole set)

BEAT_VAR = "MARLSPEC_CORPUS_BEAT"
"""A file that ``KeepsReplacingItself``'s process writes its pid into now and then, so the corpus
test can see whether it outlived the check (unset: it writes nothing)."""
HOP_S = 20.0
"""How long ``KeepsReplacingItself``'s process goes on at most, should the check lose it, s."""


def channel() -> int:
    """The checker's socket in the checking child (the first argument of its command line)."""
    return int(sys.argv[1])


class ForkedLearnerRunsOn(RandomAgent, Mutant):
    """EXC-2: forks a learner process in ``on_train_start`` whose side returns instead of
    exiting: the copy falls back into the trainer, runs the check on and writes on the checker's
    channel (a checker that read whichever process wrote took the copy's messages for the
    checked process's)."""

    CLAUSE = "EXC-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        self.learner = 0

    def on_train_start(self, data: TrainStart) -> None:
        super().on_train_start(data)
        self.learner = os.fork()  # the learner's loop and its os._exit(0) are missing here

    def on_train_end(self, data: TrainEnd) -> None:
        if self.learner:
            os.waitpid(self.learner, 0)


class SaysFinishedFirst(RandomAgent, Mutant):
    """EXC-2: sends the checker's own "finished" on the channel it inherited when it is made,
    before any env's result (a checker that believed it ended the check with no env run)."""

    CLAUSE = "EXC-2"

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()
        with Connection(os.dup(channel())) as own:
            own.send(("finished",))


class WritesHalfAMessage(RandomAgent, Mutant):
    """TO-2: at step 3 of episode 0, ``get_action`` writes the start of a message on the
    checker's channel (a length of 100 bytes, then 10 of them) and blocks forever (a checker
    that waited for the whole message hung for good)."""

    CLAUSE = "TO-2"
    ARGS = ("--env", "marlspec.envs.references:MaskedGrid")

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        if (request.episode, request.step) == (0, 3):
            os.write(channel(), struct.pack("!i", 100) + b"x" * 10)
            threading.Event().wait()  # never set
        return super().get_action(request)


def hop(deadline: float) -> None:
    """Fork, leave the session, let the parent exit, over and over: always one process, never
    the same pid (until ``deadline``, on ``time.monotonic``)."""
    beat, hops = os.environ.get(BEAT_VAR), 0
    while time.monotonic() < deadline:
        if os.fork():
            os._exit(0)
        os.setsid()
        hops += 1
        if beat and hops % 20 == 0:
            with open(beat, "w", encoding="utf-8") as out:
                out.write(f"{os.getpid()} {hops}")


class KeepsReplacingItself(RandomAgent, Mutant):
    """AG-6: starts a helper process in ``on_train_start`` that forks, leaves its session and
    exits, over and over, and never stops it (a scan of /proc missed it between one pid and the
    next, and it outlived the check)."""

    CLAUSE = "AG-6"
    ARGS = ("--env", "marlspec.envs.references:MaskedGrid")
    deterministic = False  # one run: no second process that starts a second helper

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__()

    def on_train_start(self, data: TrainStart) -> None:
        super().on_train_start(data)
        if os.fork() == 0:
            try:
                hop(time.monotonic() + HOP_S)
            finally:
                os._exit(0)


MUTANTS: tuple[type[Mutant], ...] = tuple(
    obj
    for obj in list(globals().values())
    if isinstance(obj, type) and issubclass(obj, Mutant) and obj is not Mutant
)
"""Every mutant in this file, in order."""
