"""Transition completeness and integrity (TC clauses).

:func:`joint_action_findings` and :func:`outcome_findings` are what the trainer checks before it
builds a ``StepData`` at all (a transition with holes cannot be built, so these always raise).
:class:`TransitionValidator` checks, on every ``after_step``, what a well-formed ``StepData`` can
still get wrong: done agents that stay (TC-3), broken continuity (TC-4), non-finite rewards
(TC-5: every reward the step carries, the active agents' and any other agent's, such as an AEC
env's waiting player), and, for StepData built elsewhere, TC-1 and TC-2 again.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Collection, Mapping
from dataclasses import replace
from typing import Any

from marlspec.contracts.needs import Needs
from marlspec.contracts.records import ResetData, StepData
from marlspec.trainer.hooks import Callback

from .compare import values_equal
from .findings import Finding, FindingLog, brief

__all__ = [
    "TransitionValidator",
    "joint_action_findings",
    "outcome_findings",
    "reward_findings",
]

_OUTCOME_PARTS = ("reward", "termination", "truncation", "info", "next observation")


def joint_action_findings(active: Collection[Any], actions: Mapping[Any, Any]) -> list[Finding]:
    """TC-1: exactly one action per active agent."""
    if len(actions) == len(active) and actions.keys() >= set(active):
        return []
    missing = [a for a in active if a not in actions]
    extra = [a for a in actions if a not in active]
    found = []
    if missing:
        found.append(
            Finding(
                "TC-1",
                f"no action for active agent(s) {brief(missing)}; the joint "
                "action must cover every active agent",
                agent=str(missing[0]),
            )
        )
    if extra:
        found.append(
            Finding(
                "TC-1",
                f"actions for agent(s) {brief(extra)} that are not active; answer "
                "only for request.agents",
                agent=str(extra[0]),
            )
        )
    return found


def outcome_findings(
    active: Collection[Any],
    rewards: Mapping[Any, Any],
    terminations: Mapping[Any, Any],
    truncations: Mapping[Any, Any],
    infos: Mapping[Any, Any],
    next_observations: Mapping[Any, Any],
) -> list[Finding]:
    """TC-2: every active agent has reward, termination, truncation, info and next observation
    (one membership test per agent and part when all is there: cheaper, measured, than five
    ``keys() >= set`` tests on a few agents)."""
    for agent in active:
        if (
            agent not in rewards
            or agent not in terminations
            or agent not in truncations
            or agent not in infos
            or agent not in next_observations
        ):
            break
    else:
        return []
    parts = (rewards, terminations, truncations, infos, next_observations)
    found = []
    for agent in active:
        absent = [name for name, d in zip(_OUTCOME_PARTS, parts, strict=True) if agent not in d]
        if absent:
            found.append(
                Finding(
                    "TC-2",
                    f"the step returned no {', no '.join(absent)} for active agent {agent!r}",
                    agent=str(agent),
                )
            )
    return found


def reward_findings(rewards: Mapping[Any, Any], source: str = "") -> list[Finding]:
    """TC-5: rewards are finite real numbers. ``source`` says where a reward was read when it is
    not the step's rewards (``" in last()"``), after the agent in each message."""
    found = []
    for agent, reward in rewards.items():
        if type(reward) is float and reward - reward == 0.0:  # finite (inf and NaN give NaN)
            continue
        if isinstance(reward, bool) or not isinstance(reward, numbers.Real):
            found.append(
                Finding(
                    "TC-5",
                    f"reward of {agent!r}{source} must be a real number, got "
                    f"{type(reward).__name__} {brief(reward)}",
                    agent=str(agent),
                )
            )
        elif not _finite_as_float(reward):
            found.append(
                Finding(
                    "TC-5",
                    f"reward of {agent!r}{source} is {brief(reward)}; rewards must be finite, "
                    "within a float's range (learners add them as floats)",
                    agent=str(agent),
                )
            )
    return found


def _finite_as_float(reward: numbers.Real) -> bool:
    """Whether ``reward`` is finite as a float: an int or Fraction past a float's range
    (``math.isfinite`` raises OverflowError for it) is not."""
    try:
        return math.isfinite(reward)
    except OverflowError:
        return False


class TransitionValidator(Callback):
    """Checks every transition for TC-1 to TC-5 and reports to ``log``."""

    reads = Needs.OBSERVATIONS | Needs.INFOS  # TC-2 looks for every part, TC-4 compares obs

    def __init__(self, log: FindingLog) -> None:
        self.log = log
        self._last: StepData | None = None

    def on_reset(self, data: ResetData) -> None:
        self._last = None

    def after_step(self, data: StepData) -> None:
        found = joint_action_findings(data.agents, data.actions)
        found += outcome_findings(
            data.agents,
            data.rewards,
            data.terminations,
            data.truncations,
            data.infos,
            data.next_observations,
        )
        rewards, terms, truncs = data.rewards, data.terminations, data.truncations
        found += reward_findings(rewards)  # every reward: an AEC env's waiting player's too
        next_live = set(data.next_agents)
        for agent in data.agents:
            if agent not in terms or agent not in truncs:
                continue
            done = bool(terms[agent] or truncs[agent])
            if done and agent in next_live:
                found.append(
                    Finding(
                        "TC-3",
                        f"agent {agent!r} is done but still live after the "
                        "step; remove it from env.agents",
                        agent=str(agent),
                    )
                )
            elif not done and agent not in next_live:
                found.append(
                    Finding(
                        "TC-3",
                        f"agent {agent!r} left without terminating or "
                        "truncating; mark it done in the step it leaves",
                        agent=str(agent),
                    )
                )
        last = self._last
        if last is not None and last.step + 1 == data.step:
            before, now = last.next_observations, data.observations
            for agent in data.agents:
                if (
                    agent in before
                    and agent in last.agents
                    and before[agent] is not now.get(agent)
                    and not values_equal(before[agent], now.get(agent))
                ):
                    found.append(
                        Finding(
                            "TC-4",
                            f"the observation of {agent!r} at step {data.step} differs from "
                            f"its next observation at step {last.step}",
                            agent=str(agent),
                        )
                    )
        self._last = data
        if found:
            self.log.report(replace(f, episode=data.episode, step=data.step) for f in found)
