"""Certifying an agent: a learner with a background thread that passes every check-agent clause."""

from __future__ import annotations

import copy
import queue
import threading

import numpy as np

from marlspec import ActionRequest, EnvSpec, Flush, StepData, TrainEnd, TrainStart
from marlspec.conformance import check_agent


class Bandit:
    """Greedy over each action's mean reward; the means are learned on a worker thread."""

    deterministic = True  # AG-7: a fresh agent with the same seed acts the same

    def __init__(self, spec: EnvSpec) -> None:
        self.n = {agent: int(spec.action_spaces[agent].n) for agent in spec.possible_agents}
        self.means = {agent: np.zeros(n) for agent, n in self.n.items()}  # the worker's
        self.counts = {agent: np.zeros(n) for agent, n in self.n.items()}
        self.policy = copy.deepcopy(self.means)  # what acting reads; changes only in on_flush
        self._inbox: queue.Queue[StepData | None] = queue.Queue()
        self._pending = 0
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None

    def get_action(self, request: ActionRequest) -> dict[str, int]:
        actions = {}
        for agent in request.agents:
            mask = request.infos[agent]["action_mask"]  # AG-1: choose only allowed actions
            values = np.where(mask == 1, self.policy[agent], -np.inf)
            actions[agent] = int(np.argmax(values))
        return actions

    def on_train_start(self, data: TrainStart) -> None:
        self._worker = threading.Thread(target=self._learn, name="bandit-learner")
        self._worker.start()

    def after_step(self, data: StepData) -> None:
        with self._lock:
            self._pending += 1
        self._inbox.put(data)  # AG-4: hand the transition over and return at once

    def _learn(self) -> None:
        while (data := self._inbox.get()) is not None:
            for agent in data.agents:
                action = int(data.actions[agent])
                self.counts[agent][action] += 1
                mean = self.means[agent]  # the running mean of this action's rewards
                mean[action] += (data.rewards[agent] - mean[action]) / self.counts[agent][action]
            with self._lock:
                self._pending -= 1
            self._inbox.task_done()
        self._inbox.task_done()

    def pending_work(self) -> int:
        """Transitions queued or being learned from (checked right after on_flush: AG-5)."""
        with self._lock:
            return self._pending

    def on_flush(self, data: Flush) -> None:
        self._inbox.join()  # AG-5: the barrier; every transition of the episode is learned
        self.policy = copy.deepcopy(self.means)

    def on_train_end(self, data: TrainEnd) -> None:
        if self._worker is not None:  # AG-6: nothing may outlive the run
            self._inbox.put(None)
            self._worker.join()
            self._worker = None

    def state_dict(self) -> dict[str, dict[str, np.ndarray]]:
        """AG-8: everything acting depends on."""
        return copy.deepcopy({"means": self.means, "counts": self.counts, "policy": self.policy})

    def load_state_dict(self, state: dict[str, dict[str, np.ndarray]]) -> None:
        state = copy.deepcopy(state)
        self.means, self.counts, self.policy = state["means"], state["counts"], state["policy"]


def make_agent(spec: EnvSpec) -> Bandit:
    """The agent factory: check-agent calls it with the env's EnvSpec."""
    return Bandit(spec)


if __name__ == "__main__":  # the check imports this file in a child process: no re-entry there
    report = check_agent(
        f"{__file__}:make_agent", env="marlspec.envs.references:MaskedGrid", episodes=3
    )
    print(f"verdict: {report.verdict}")
    for check in report.checks:
        print(f"{check.name}: {check.status}")
