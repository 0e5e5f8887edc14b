"""Writing an agent: a scripted agent for two ids, a learning agent for the third."""

import queue
import threading

from marlspec import ActionRequest, EpisodeEnd, Flush, RandomAgent, StepData, TrainEnd, Trainer
from marlspec.envs.rendezvous import RendezvousEnv

STAY, UP, DOWN, LEFT, RIGHT = range(5)


class GoalSeeker:
    """Moves straight to the goal. Any object with get_action is an agent."""

    def __init__(self) -> None:
        self.episodes = 0

    def get_action(self, request: ActionRequest) -> dict[str, int]:
        actions = {}
        for agent in request.agents:  # answer for exactly these ids
            x, y, goal_x, goal_y, _ = request.observations[agent]
            if goal_x > x:
                actions[agent] = RIGHT
            elif goal_x < x:
                actions[agent] = LEFT
            elif goal_y > y:
                actions[agent] = UP
            elif goal_y < y:
                actions[agent] = DOWN
            else:
                actions[agent] = STAY
        return actions

    def on_episode_end(self, data: EpisodeEnd) -> None:  # an optional hook, found by its name
        self.episodes += 1


class BackgroundLearner(RandomAgent):
    """Acts at random; "learns" on a worker thread so that acting never waits for learning."""

    def __init__(self, seed: int) -> None:
        super().__init__(seed)
        self.learned = 0
        self._inbox: queue.Queue[StepData | None] = queue.Queue()
        self._worker = threading.Thread(target=self._learn, daemon=True)
        self._worker.start()

    def _learn(self) -> None:
        while self._inbox.get() is not None:  # a real learner updates its model from each one
            self.learned += 1
            self._inbox.task_done()
        self._inbox.task_done()

    def after_step(self, data: StepData) -> None:
        self._inbox.put(data)  # hand the transition over; return at once

    def on_flush(self, data: Flush) -> None:
        self._inbox.join()  # the barrier: every transition of the episode is learned

    def on_train_end(self, data: TrainEnd) -> None:
        self._inbox.put(None)
        self._worker.join()


seeker = GoalSeeker()
learner = BackgroundLearner(seed=0)
agents = {"agent_0": seeker, "agent_1": seeker, "agent_2": learner}
with Trainer(RendezvousEnv, agents) as trainer:
    summary = trainer.run(episodes=2, seed=0)

print(f"status: {summary.status}, steps: {summary.steps}")
for episode, returns in enumerate(summary.returns):
    print(f"episode {episode} returns: " + ", ".join(f"{a}={r:.2f}" for a, r in returns.items()))
print(f"GoalSeeker saw {seeker.episodes} episodes end")
print(f"BackgroundLearner learned from {learner.learned} transitions")
