"""``TimedQMIX``: the QMIX agent with what the action-age experiment measures about its learner.

It is :class:`~marlspec.agents.qmix.QMIX` unchanged, plus three observations made on the side:
how long each update took (wall clock, as the learner measured it on whichever thread or
process ran it), whether an update ran or was
running between a step's observation and its action, and which parameter version the action was
computed with. Needs torch (imports ``marlspec.agents.qmix``).
"""

from __future__ import annotations

from marlspec.agents.qmix import QMIX, QMIXConfig
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import AgentId, ResetData, StepData
from marlspec.trainer.agent import ActionRequest

__all__ = ["ActionContext", "TimedQMIX"]


class ActionContext:
    """What the learner was doing when one joint action was computed.

    Attributes:
        update_in_progress: an update was running when the action was computed, or one ran (or
            finished) since the agent received the previous step's observation.
        version: the parameter version the action was computed with.
        updates_done: updates completed when the action was computed.
    """

    __slots__ = ("update_in_progress", "updates_done", "version")

    def __init__(self, update_in_progress: bool, version: int, updates_done: int) -> None:
        self.update_in_progress = update_in_progress
        self.version = version
        self.updates_done = updates_done


class TimedQMIX(QMIX):
    """QMIX that records its update times and the learner's state at each action."""

    def __init__(self, spec: EnvSpec, config: QMIXConfig | None = None) -> None:
        super().__init__(spec, config)
        self._done_at_observation = 0
        self.last_action = ActionContext(False, 0, 0)
        """The context of the newest ``get_action``."""

    def get_action(self, request: ActionRequest) -> dict[AgentId, int]:
        learner = self.learner
        running, done = learner.running, learner.done
        actions = super().get_action(request)
        self.last_action = ActionContext(
            running or learner.running or done != self._done_at_observation, self.version, done
        )
        return actions

    def on_reset(self, data: ResetData) -> None:
        self._done_at_observation = self.learner.done
        super().on_reset(data)

    def after_step(self, data: StepData) -> None:
        # the step's observation has arrived: what runs from here on delays the next action
        self._done_at_observation = self.learner.done
        super().after_step(data)

    def update_times(self) -> list[float]:
        """Wall-clock duration of every completed update, in order (a copy: safe while the
        learner runs)."""
        return self.learner.update_times()
