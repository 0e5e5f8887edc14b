"""TC-6 for an action the env keeps and edits at a later call.

The probe compares each mutable action (an array, a dict) it handed the env after the step that
was handed it and again after each of the next ``depth`` calls (1 for the trainer's
:class:`IntegrityProbe`, ``CHECK_PROBE_DEPTH`` for the env host of ``marlspec check``); what
changed between two calls, while the env was not running (an agent that rewrites its own output
buffer), is dropped unreported. The corpus mutant ``SmoothsActionsLater`` proves the check's
path through the CLI.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from corpus import mutants

from marlspec import RandomAgent, Trainer
from marlspec.checks import FindingLog, Mode
from marlspec.envs import IntegrityProbe
from marlspec.envs.base import WindowedIntegrityProbe
from marlspec.envs.references import BoxControl
from marlspec.errors import ContractViolation
from marlspec.trainer.acting import freeze_actions


def test_an_env_that_edits_the_action_it_was_handed_one_step_earlier_fails_tc6() -> None:
    # a red team's env kept the previous step's action arrays and smoothed them in place
    # (old *= 0.5) at the next step, rewriting the agents' kept answers: certified, the probe
    # compared each step's own joint action only
    env = mutants.SmoothsActionsLater
    with Trainer(env, RandomAgent(seed=0), validation="collect") as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    tc6 = [f for f in summary.findings if f.clause == "TC-6"]
    assert {f.clause for f in summary.findings} == {"TC-6"}
    assert (tc6[0].step, tc6[0].agent) == (1, "agent_0")  # the step that changed it
    assert all("handed one call earlier" in f.message for f in tc6)
    with (
        Trainer(env, RandomAgent(seed=0)) as strict,
        pytest.raises(ContractViolation) as caught,
    ):
        strict.run(episodes=1, seed=0)
    assert caught.value.clause == "TC-6"


def _edits_later(probe: IntegrityProbe, lag: int, recorded: bool, steps: int = 8) -> None:
    """Steps ``probe`` as an adapter does; at each step the env halves the action array it was
    handed ``lag`` calls earlier."""
    probe.reset()
    probe.received({}, {})
    handed: list[np.ndarray] = []
    for t in range(steps):
        actions = {"a": np.full(2, float(t + 1)), "b": 1}
        sent = probe.send(actions, freeze_actions(actions) if recorded else None)
        handed.append(sent["a"])
        if t >= lag:
            handed[t - lag] *= 0.5
        probe.received({}, {})


@pytest.mark.parametrize("recorded", [True, False], ids=["trainer-copy", "own-copy"])
@pytest.mark.parametrize("lag", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("depth", [1, 2, 4])
def test_an_action_edited_within_the_probe_depth_is_found_once_at_the_call_that_edits_it(
    depth: int, lag: int, recorded: bool
) -> None:
    log = FindingLog(Mode.COLLECT)
    probe = IntegrityProbe(log) if depth == 1 else WindowedIntegrityProbe(log, depth)
    _edits_later(probe, lag, recorded)
    tc6 = [f for f in log.findings if f.clause == "TC-6"]
    if lag > depth:
        assert tc6 == []
    else:
        assert len(tc6) == 8 - lag  # each edited action once
        calls = "one call" if lag == 1 else f"{lag} calls"
        assert all(f"handed {calls} earlier" in f.message and f.agent == "a" for f in tc6)


def test_an_action_changed_between_two_calls_is_not_the_envs_doing() -> None:
    # an agent that reuses its output buffer rewrites the array the env was handed before the
    # env's next call: no finding (the env did not run then)
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    probe.reset()
    probe.received({}, {})
    buffer = np.zeros(2)
    for t in range(8):
        buffer[:] = t  # the agent's answer, written into the array it answered with before
        probe.send({"a": buffer}, freeze_actions({"a": buffer}))
        probe.received({}, {})
    assert log.findings == []


class ReusesItsBuffer:
    """A correct agent for BoxControl that answers with the same array every step, rewritten."""

    def __init__(self) -> None:
        self.buffers: dict[str, np.ndarray] = {}
        self.rng = np.random.default_rng(0)

    def get_action(self, request: Any) -> dict[str, np.ndarray]:
        answer = {}
        for agent in request.agents:
            buffer = self.buffers.setdefault(agent, np.zeros(2, np.float32))
            buffer[:] = self.rng.uniform(-1, 1, 2)
            answer[agent] = buffer
        return answer


def test_an_agent_that_rewrites_its_own_answer_array_is_no_tc6_finding_against_the_env() -> None:
    with Trainer(BoxControl, ReusesItsBuffer()) as trainer:  # strict: any finding raises
        summary = trainer.run(episodes=3, seed=0)
    assert summary.findings == ()
    assert summary.steps > 10


def test_actions_never_edited_over_two_episodes_are_no_finding() -> None:
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    for _episode in range(2):
        _edits_later(probe, lag=10, recorded=True)  # handed, never edited
    assert log.findings == []


def test_an_env_that_puts_a_number_where_it_was_handed_an_array_fails_tc6_and_no_more() -> None:
    # the probe compared such a dict with ==, and numpy's elementwise answer raised ValueError
    log = FindingLog(Mode.COLLECT)
    probe = IntegrityProbe(log)
    probe.reset()
    probe.received({}, {})
    handed = probe.send({"a": np.zeros(2)})
    handed["a"] = 0
    probe.received({}, {})
    assert [(f.clause, f.agent) for f in log.findings] == [("TC-6", "a")]
