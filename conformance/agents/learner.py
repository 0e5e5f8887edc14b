"""Reference learning agent: tabular Q-learning on a background learner thread.

``marlspec check-agent conformance/agents/learner.py:q_learner`` must pass every clause,
AG-5 (flush barrier), AG-7 (declared determinism) and AG-8 (``state_dict``) included.

How it keeps acting independent of learning:

* ``after_step`` only puts the transition into a queue; the learner thread applies the updates to
  a *live* table, so the action path never waits for learning (AG-4);
* ``get_action`` reads a *snapshot* of the table that changes only in ``on_flush``, after the
  queue has been drained (AG-5), so the actions do not depend on how far the thread has got:
  same seed, same actions (AG-7);
* exploration draws from one generator per agent id, seeded from ``TrainStart.seed`` and the id;
  ``state_dict()`` holds the snapshot and every generator's state, so a reloaded copy acts
  identically (AG-8);
* the thread starts in ``on_train_start`` and is stopped and joined in ``on_train_end`` (AG-6).
"""

from __future__ import annotations

import copy
import itertools
import queue
import threading
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from marlspec import ActionRequest, Callback, EnvSpec, Flush, StepData, TrainEnd, TrainStart

_STOP = object()
"""The sentinel that ends the learner thread."""


def action_choices(space: Any) -> list[Any]:
    """The finite set of actions the learner chooses among, for the common space kinds."""
    if isinstance(space, spaces.Discrete):
        return [int(space.start) + i for i in range(int(space.n))]
    if isinstance(space, spaces.MultiDiscrete):
        ranges = [range(int(n)) for n in np.asarray(space.nvec).reshape(-1)]
        shape = np.asarray(space.nvec).shape
        return [
            np.asarray(combo, dtype=space.dtype).reshape(shape) + np.asarray(space.start)
            for combo in itertools.product(*ranges)
        ]
    if isinstance(space, spaces.Box):
        low = np.where(np.isfinite(space.low), space.low, -1.0)
        high = np.where(np.isfinite(space.high), space.high, 1.0)
        levels = [low, (low + high) / 2, high]
        return [
            np.array([levels[k][i] for i, k in enumerate(combo)], dtype=space.dtype).reshape(
                space.shape
            )
            for combo in itertools.product(range(3), repeat=int(np.prod(space.shape)))
        ]
    raise TypeError(f"QLearner does not support {type(space).__name__} action spaces")


def _mask_of(observation: Any, info: Mapping[str, Any]) -> np.ndarray | None:
    if isinstance(observation, Mapping) and "action_mask" in observation:
        return np.asarray(observation["action_mask"])
    if "action_mask" in info:
        return np.asarray(info["action_mask"])
    return None


class QLearner(Callback):
    """Epsilon-greedy tabular Q-learning; updates run on a learner thread.

    Args:
        spec: the env's agent ids and spaces (what the factory receives).
        epsilon: exploration rate.
        alpha: learning rate.
        gamma: discount.
    """

    deterministic = True
    """Same run seed, same actions: acting reads a snapshot that changes only in on_flush."""

    def __init__(
        self, spec: EnvSpec, epsilon: float = 0.2, alpha: float = 0.5, gamma: float = 0.9
    ) -> None:
        self.spec = spec
        self.epsilon, self.alpha, self.gamma = epsilon, alpha, gamma
        self.choices = {a: action_choices(spec.action_spaces[a]) for a in spec.possible_agents}
        self.seed: int | None = None
        self.live: dict[tuple[str, bytes], np.ndarray] = {}
        self.policy: dict[tuple[str, bytes], np.ndarray] = {}
        self.rngs: dict[str, np.random.Generator] = {}
        self.updates = 0
        self._queue: queue.Queue[Any] = queue.Queue()
        self._pending = 0
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    # -- acting (reads only the snapshot) -------------------------------------------------

    def _key(self, agent: str, observation: Any) -> tuple[str, bytes]:
        flat = spaces.flatten(self.spec.observation_spaces[agent], observation)
        return agent, np.round(np.asarray(flat, dtype=np.float64), 1).tobytes()

    def _rng(self, agent: str) -> np.random.Generator:
        rng = self.rngs.get(agent)
        if rng is None:
            base = 0 if self.seed is None else self.seed
            rng = np.random.default_rng([base, zlib.crc32(agent.encode())])
            self.rngs[agent] = rng
        return rng

    def get_action(self, request: ActionRequest) -> dict[str, Any]:
        actions = {}
        for agent in request.agents:
            choices = self.choices[agent]
            mask = _mask_of(request.observations[agent], request.infos.get(agent, {}))
            if not isinstance(request.action_spaces[agent], spaces.Discrete):
                mask = None  # masks are for Discrete spaces (AG-1)
            allowed = [i for i in range(len(choices)) if mask is None or mask[i]]
            rng = self._rng(agent)
            explore = rng.random() < self.epsilon
            values = self.policy.get(self._key(agent, request.observations[agent]))
            if explore or values is None:
                index = allowed[int(rng.integers(len(allowed)))]
            else:
                index = max(allowed, key=lambda i: values[i])
            actions[agent] = choices[index]
        return actions

    # -- learning (on the learner thread) --------------------------------------------------

    def _learn(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is _STOP:
                    return
                self._update(item)
            finally:
                with self._lock:
                    self._pending -= item is not _STOP
                self._queue.task_done()

    def _values(self, key: tuple[str, bytes]) -> np.ndarray:
        values = self.live.get(key)
        if values is None:
            values = self.live[key] = np.zeros(len(self.choices[key[0]]))
        return values

    def _index(self, agent: str, action: Any) -> int:
        for i, choice in enumerate(self.choices[agent]):
            if np.array_equal(np.asarray(choice), np.asarray(action)):
                return i
        raise ValueError(f"{agent}: {action!r} is not one of the learner's actions")

    def _update(self, data: StepData) -> None:
        for agent in data.agents:
            key = self._key(agent, data.observations[agent])
            values = self._values(key)
            index = self._index(agent, data.actions[agent])
            target = float(data.rewards[agent])
            if not data.terminations[agent]:
                after = self._values(self._key(agent, data.next_observations[agent]))
                target += self.gamma * float(after.max())
            values[index] += self.alpha * (target - values[index])
        self.updates += 1

    # -- hooks -----------------------------------------------------------------------------

    def on_train_start(self, data: TrainStart) -> None:
        self.seed = data.seed
        self.rngs = {}
        self._thread = threading.Thread(target=self._learn, name="q-learner", daemon=True)
        self._thread.start()

    def after_step(self, data: StepData) -> None:
        with self._lock:
            self._pending += 1
        self._queue.put(data)  # hand over and return: acting never waits for learning

    def pending_work(self) -> int:
        """Transitions queued or being learned from (AG-5)."""
        with self._lock:
            return self._pending

    def on_flush(self, data: Flush) -> None:
        self._queue.join()  # the barrier: every transition of the episode is learned
        self.policy = copy.deepcopy(self.live)

    def on_train_end(self, data: TrainEnd) -> None:
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None

    # -- checkpoints -----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything acting depends on: the snapshot, the seed and the generators' states."""
        return {
            "seed": self.seed,
            "policy": copy.deepcopy(self.policy),
            "rngs": {a: rng.bit_generator.state for a, rng in self.rngs.items()},
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.seed = state["seed"]
        self.policy = copy.deepcopy(dict(state["policy"]))
        self.live = copy.deepcopy(self.policy)
        self.rngs = {}
        for agent, rng_state in state["rngs"].items():
            rng = np.random.default_rng()
            rng.bit_generator.state = rng_state
            self.rngs[agent] = rng


def q_learner(spec: EnvSpec) -> QLearner:
    """The agent factory ``marlspec check-agent`` calls with the env's spec."""
    return QLearner(spec)
