"""Failures in the checks after the run (determinism, reload) keep what the run found.

``marlspec check-agent`` runs a second fresh agent (AG-7) and loads the agent's state into a
third (AG-8) after the run. An exception, a hang or a crash there is the agent's finding (EXC-2,
TO-2), and the env's earlier findings (here a TC-1 in the run) are kept, not replaced by one
"the check of the agent failed".
"""

from __future__ import annotations

import textwrap

import pytest

from marlspec.conformance import check_agent

BOX = "marlspec.envs.references:BoxControl"

AGENTS = '''
import os
import threading

from marlspec import RandomAgent

MADE = []


class AnswersForNobodyOnce(RandomAgent):
    """TC-1 at step 1 of episode 0 of the run (only the first agent the factory makes)."""

    deterministic = False

    def __init__(self, spec):
        super().__init__()
        MADE.append(self)
        self.first = len(MADE) == 1

    def get_action(self, request):
        if self.first and (request.episode, request.step) == (0, 1):
            return {"nobody": 0}
        return super().get_action(request)


class FactoryRaisesTheSecondTime(AnswersForNobodyOnce):
    deterministic = True

    def __init__(self, spec):
        if MADE:
            raise RuntimeError("the policy file is locked by the first agent")
        super().__init__(spec)


class FreshAgentRaises(AnswersForNobodyOnce):
    """Both agents answer for nobody at (0, 1); only the fresh one raises, at (0, 0)."""

    deterministic = True

    def get_action(self, request):
        if (request.episode, request.step) == (0, 1):
            return {"nobody": 0}
        if not self.first and (request.episode, request.step) == (0, 0):
            raise RuntimeError("second agent lost its model")
        return super().get_action(request)


class LoadStateRaises(AnswersForNobodyOnce):
    def state_dict(self):
        return {"weights": [1, 2, 3]}

    def load_state_dict(self, state):
        raise KeyError("optimizer")


class StateDictHangs(AnswersForNobodyOnce):
    def state_dict(self):
        threading.Event().wait()

    def load_state_dict(self, state):
        pass


class CrashesInLoadState(AnswersForNobodyOnce):
    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        os._exit(3)
'''


@pytest.fixture(scope="module")
def agents(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("agents") / "phase_agents.py"
    path.write_text(textwrap.dedent(AGENTS), encoding="utf-8")
    return str(path)


def statuses(report) -> dict[str, str]:
    return {c.name: c.status.value for c in report.checks}


def test_a_factory_that_raises_for_the_determinism_run_keeps_the_runs_tc1(agents):
    report = check_agent(f"{agents}:FactoryRaisesTheSecondTime", env=BOX, episodes=2)
    assert {f.clause for f in report.violations} == {"TC-1", "EXC-2"}
    assert not any("the check of the agent failed" in f.message for f in report.violations)
    assert statuses(report)["AG-7"] == "skip"  # not judged, not passed


def test_a_fresh_agent_that_raises_in_the_determinism_run_is_exc2(agents):
    report = check_agent(f"{agents}:FreshAgentRaises", env=BOX, episodes=2)
    assert {f.clause for f in report.violations} == {"TC-1", "EXC-2"}
    assert statuses(report)["AG-7"] == "skip"


def test_load_state_dict_that_raises_keeps_the_runs_tc1(agents):
    report = check_agent(f"{agents}:LoadStateRaises", env=BOX, episodes=2)
    assert {f.clause for f in report.violations} == {"TC-1", "EXC-2"}
    assert not any("the check of the agent failed" in f.message for f in report.violations)
    assert statuses(report)["AG-8"] == "skip"


@pytest.mark.parametrize(
    ("name", "clause"), [("StateDictHangs", "TO-2"), ("CrashesInLoadState", "EXC-2")]
)
def test_a_hang_or_crash_in_the_reload_check_keeps_the_runs_tc1(agents, name, clause):
    report = check_agent(f"{agents}:{name}", env=BOX, episodes=2, timeout=1.0)
    assert {f.clause for f in report.violations} == {"TC-1", clause}
