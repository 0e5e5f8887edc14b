"""Writing a callback: observe the event stream, and stop a run by request."""

from marlspec import Callback, EpisodeEnd, RandomAgent, StepData, Trainer, TrainStart
from marlspec.envs.rendezvous import RendezvousEnv


class Departures(Callback):
    """Counts the agents that reach the goal. Only overridden hooks are ever called."""

    def __init__(self) -> None:
        self.arrived: list[str] = []

    def after_step(self, data: StepData) -> None:
        self.arrived += [agent for agent in data.agents if data.terminations[agent]]

    def on_episode_end(self, data: EpisodeEnd) -> None:
        print(f"episode {data.episode}: {data.steps} steps, ended: {data.reason}")


class StepBudget(Callback):
    """Stops the run after a number of steps, through the RunControl of on_train_start."""

    def __init__(self, steps: int) -> None:
        self.steps = steps
        self.taken = 0

    def on_train_start(self, data: TrainStart) -> None:
        self.control = data.control

    def after_step(self, data: StepData) -> None:
        self.taken += 1
        if self.taken == self.steps:
            self.control.request_stop("step budget reached")


departures = Departures()
with Trainer(RendezvousEnv, RandomAgent(seed=0), [departures, StepBudget(80)]) as trainer:
    summary = trainer.run(episodes=5, seed=0)
print(f"status: {summary.status} ({summary.stop_reason}), steps: {summary.steps}")
print(f"arrivals: {len(departures.arrived)}")


class StopOnFirstArrival(Callback):
    """Stops the run through Trainer.request_stop (any code holding the trainer may call it)."""

    def __init__(self) -> None:
        self.trainer: Trainer | None = None

    def after_step(self, data: StepData) -> None:
        if self.trainer is not None and any(data.terminations.values()):
            self.trainer.request_stop(f"first arrival in episode {data.episode}")


watcher = StopOnFirstArrival()
with Trainer(RendezvousEnv, RandomAgent(seed=1), [watcher]) as trainer:
    watcher.trainer = trainer
    summary = trainer.run(episodes=5, seed=1)
print(f"status: {summary.status} ({summary.stop_reason}), episodes: {summary.episodes}")
