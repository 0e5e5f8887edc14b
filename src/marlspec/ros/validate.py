"""Checks of the ROS clauses on the typed extras of resets and steps (no ROS needed).

:class:`RosValidator` is a callback: attach it to a ``Trainer`` running any env that offers
:class:`~marlspec.ros.commit.CommitMilestone` and :class:`~marlspec.ros.commit.ActionAge`
extras (the connector, a replay of a connector's run, a third-party connector) and it checks
ROS-1 (commit milestone) and ROS-3 (action_age and stability) on
every ``on_reset`` and ``after_step``. In strict mode a finding raises ``ContractViolation``
(the trainer reports it; ``RunSummary.findings`` holds the clause). ROS-2 is about messages on
the wire, which records do not show: the connector's board checks it (a record whose commit went
back also breaks ROS-1 or ROS-3, since every target lies after the commit the agent acted on).
"""

from __future__ import annotations

from collections.abc import Mapping

from marlspec.checks.findings import Finding, FindingLog, Mode
from marlspec.contracts.records import AgentId, ResetData, StepData
from marlspec.trainer.hooks import Callback

from .commit import ActionAge, CommitMilestone, Stability, stability_of

__all__ = ["RosValidator", "ros_findings"]


def _reset_findings(data: ResetData) -> list[Finding]:
    found: list[Finding] = []
    milestone = data.extras.get(CommitMilestone)
    if milestone is None:
        found.append(Finding("ROS-1", "the reset offers no CommitMilestone extras payload"))
    else:
        for agent in data.agents:
            commit = milestone.observed.get(agent)
            if commit is None:
                found.append(
                    Finding("ROS-1", f"the reset gives no commit for {agent!r}", agent=agent)
                )
            elif commit < milestone.target:
                found.append(
                    Finding(
                        "ROS-1",
                        f"the initial observation of {agent!r} is of commit {commit}, before the "
                        f"reset's commit {milestone.target}: an observation from before the "
                        "reset was taken",
                        agent=agent,
                    )
                )
    age = data.extras.get(ActionAge)
    if age is None:
        found.append(Finding("ROS-3", "the reset offers no ActionAge extras payload"))
    else:
        for agent in data.agents:
            if age.stability.get(agent) is not Stability.WAITING:
                found.append(
                    Finding(
                        "ROS-3",
                        f"after a reset the stability of {agent!r} must be -1 (waiting for the "
                        f"first action), got {age.stability.get(agent)!r}",
                        agent=agent,
                    )
                )
    return found


def _step_findings(data: StepData, last: Mapping[AgentId, int]) -> list[Finding]:
    found: list[Finding] = []
    milestone = data.extras.get(CommitMilestone)
    age = data.extras.get(ActionAge)
    if milestone is None:
        found.append(Finding("ROS-1", "the step offers no CommitMilestone extras payload"))
    if age is None:
        found.append(Finding("ROS-3", "the step offers no ActionAge extras payload"))
    truncating = age is not None and any(s is Stability.TRUNCATION for s in age.stability.values())
    for agent in data.agents:
        if milestone is not None:
            commit = milestone.observed.get(agent)
            basis = age.basis.get(agent) if age is not None else None
            if commit is None:
                found.append(
                    Finding("ROS-1", f"the step gives no commit for {agent!r}", agent=agent)
                )
            elif commit < milestone.target:
                found.append(
                    Finding(
                        "ROS-1",
                        f"the observation of {agent!r} is of commit {commit}, below the step's "
                        f"target commit {milestone.target}: the step returned before its "
                        "milestone",
                        agent=agent,
                    )
                )
            if basis is not None and milestone.target <= basis:
                found.append(
                    Finding(
                        "ROS-1",
                        f"the target commit {milestone.target} is not after commit {basis}, "
                        f"which {agent!r} acted on: the step cannot wait for a response",
                        agent=agent,
                    )
                )
        if age is not None:
            found += _age_findings(data, age, agent, last, truncating=truncating)
    return found


def _age_findings(
    data: StepData, age: ActionAge, agent: AgentId, last: Mapping[AgentId, int], *, truncating: bool
) -> list[Finding]:
    basis, applied = age.basis.get(agent), age.applied.get(agent)
    value, signal = age.age.get(agent), age.stability.get(agent)
    if basis is None or applied is None or value is None or signal is None:
        return [
            Finding(
                "ROS-3",
                f"ActionAge lacks basis, applied, age or stability for {agent!r}",
                agent=agent,
            )
        ]
    found = []
    if agent in last and basis != last[agent]:
        found.append(
            Finding(
                "ROS-3",
                f"the action of {agent!r} is said to be computed from commit {basis}, but the "
                f"observation it was given is of commit {last[agent]}",
                agent=agent,
            )
        )
    if value != applied - basis:
        found.append(
            Finding(
                "ROS-3",
                f"action_age of {agent!r} is {value}, but applied - basis = {applied} - {basis} "
                f"= {applied - basis}",
                agent=agent,
            )
        )
    elif signal is not stability_of(value):
        found.append(
            Finding(
                "ROS-3",
                f"the stability of {agent!r} is {int(signal)} for action_age {value}; it must be "
                f"{int(stability_of(value))} (1 above 1, 2 above 8)",
                agent=agent,
            )
        )
    if truncating and not (data.terminations.get(agent) or data.truncations.get(agent)):
        found.append(
            Finding(
                "ROS-3",
                f"an action_age above 8 truncates the episode, but {agent!r} was neither "
                "terminated nor truncated",
                agent=agent,
            )
        )
    return found


def ros_findings(
    record: ResetData | StepData, last: Mapping[AgentId, int] | None = None
) -> list[Finding]:
    """The ROS-1 and ROS-3 findings of one record.

    Args:
        record: a ``ResetData`` or ``StepData`` with the connector's extras.
        last: the commit of the observation each agent was last given (from the previous record
            of the episode); ``None`` for a reset.
    """
    if isinstance(record, ResetData):
        return _reset_findings(record)
    return _step_findings(record, last or {})


class RosValidator(Callback):
    """A callback checking ROS-1 and ROS-3 on every reset and step.

    Args:
        log: where findings go (default: a new log in ``mode``).
        mode: ``strict`` (a finding raises ``ContractViolation``) or ``collect``.
    """

    def __init__(self, log: FindingLog | None = None, mode: Mode | str = Mode.STRICT) -> None:
        self.log = log if log is not None else FindingLog(Mode(mode))
        self._last: dict[AgentId, int] = {}

    @property
    def findings(self) -> list[Finding]:
        """The findings so far."""
        return self.log.findings

    def on_reset(self, data: ResetData) -> None:
        milestone = data.extras.get(CommitMilestone)
        self._last = dict(milestone.observed) if milestone is not None else {}
        self.log.at(data.episode, None)
        self.log.report(_reset_findings(data))

    def after_step(self, data: StepData) -> None:
        found = _step_findings(data, self._last)
        milestone = data.extras.get(CommitMilestone)
        if milestone is not None:
            self._last.update(milestone.observed)
        self.log.at(data.episode, data.step)
        self.log.report(found)
