"""Every env-side clause the runtime checks is proven against a single-bug mutant."""

from __future__ import annotations

import functools

import pytest
from corpus import ENV_MUTANTS, ReferenceEnv, mutants
from mutants_aec import CumulativeNan, WaitingPlayerNan

import marlspec.trainer.trainer as trainer_module
from marlspec import RandomAgent, RunStatus, Trainer
from marlspec.checks import FindingLog, Mode
from marlspec.checks.validators import default_validators
from marlspec.errors import ContractViolation


def run_collect(env_factory, *, step_timeout=None, episodes=2):
    with Trainer(
        env_factory, RandomAgent(seed=1), validation="collect", step_timeout=step_timeout
    ) as trainer:
        return trainer.run(episodes=episodes, seed=0, raise_on_failure=False)


def test_the_reference_env_passes_every_check():
    summary = run_collect(ReferenceEnv)
    assert summary.findings == ()
    assert summary.status is RunStatus.COMPLETED
    assert summary.steps == 2 * ReferenceEnv.max_cycles


@pytest.mark.parametrize(
    "mutant",
    [m for m in ENV_MUTANTS if m is not mutants.HangsInStep],
    ids=lambda m: f"{m.CLAUSE}-{m.__name__}",
)
def test_each_mutant_fails_with_its_clause(mutant):
    summary = run_collect(mutant)
    clauses = {f.clause for f in summary.findings}
    assert mutant.CLAUSE in clauses, summary.findings


def test_a_hanging_env_is_reported_as_a_timeout_and_the_run_goes_on():
    try:
        summary = run_collect(mutants.HangsInStep, step_timeout=0.2)
    finally:
        mutants.HangsInStep.release.set()
    assert [f.clause for f in summary.findings] == ["TO-1", "TO-1"]
    assert summary.episodes == 2
    assert all(info.recoverable for info in summary.exceptions)


def test_strict_mode_raises_on_the_first_must_finding():
    trainer = Trainer(mutants.NanReward, RandomAgent(seed=1))
    with trainer, pytest.raises(ContractViolation) as caught:
        trainer.run(episodes=1, seed=0)
    assert caught.value.clause == "TC-5"
    assert trainer.last_summary is not None
    assert trainer.last_summary.status is RunStatus.FAILED


def test_a_should_finding_is_a_warning_not_a_violation():
    with Trainer(mutants.SharedKey, RandomAgent(seed=1)) as trainer:
        summary = trainer.run(episodes=1, seed=0)
    assert [f.clause for f in summary.warnings][:1] == ["API-6"]
    assert summary.violations == ()
    assert summary.ok


def test_with_validation_off_an_incomplete_transition_is_still_refused():
    with Trainer(mutants.MissingReward, RandomAgent(seed=1), validation=None) as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    assert [f.clause for f in summary.findings] == ["TC-2"]
    assert summary.exceptions[0].phase == "env.step"


def test_with_validation_off_semantic_checks_do_not_run():
    with Trainer(mutants.NanReward, RandomAgent(seed=1), validation=None) as trainer:
        summary = trainer.run(episodes=1, seed=0)
    assert summary.findings == ()


def test_finding_log_in_collect_mode_never_raises():
    log = FindingLog(Mode.COLLECT)
    from marlspec.checks import Finding

    log.report([Finding("TC-5", "bad")])
    assert log.clauses() == ["TC-5"]


def test_an_unknown_clause_id_is_a_bug_in_the_check():
    from marlspec.checks import Finding

    with pytest.raises(KeyError, match="unknown clause"):
        Finding("TC-99", "no such clause")


def test_with_validation_off_only_the_structural_api_checks_run():
    with Trainer(mutants.IntFlags, RandomAgent(seed=1), validation=None) as trainer:
        assert trainer.run(episodes=1, seed=0).findings == ()  # API-5 is not checked
    with Trainer(mutants.FourTuple, RandomAgent(seed=1), validation=None) as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    assert [f.clause for f in summary.findings] == ["API-1"]


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "validators"])
def test_a_nan_reward_of_the_waiting_aec_player_fails_tc5(fused, monkeypatch):
    # a red team's AEC env gave the waiting player (not the one acting) a NaN reward and was
    # certified: TC-5 looked at the acting agent's reward only
    monkeypatch.setattr(
        trainer_module, "default_validators", functools.partial(default_validators, fused=fused)
    )
    summary = run_collect(WaitingPlayerNan, episodes=1)
    assert {(f.clause, f.agent, f.step) for f in summary.findings} == {("TC-5", "agent_2", 1)}


def test_a_nan_reward_that_last_hands_the_aec_player_fails_tc5():
    # env.rewards finite, _cumulative_rewards (what last() returns, what an AEC loop learns
    # from) NaN: certified before, as the adapter reads env.rewards
    summary = run_collect(CumulativeNan, episodes=1)
    assert {(f.clause, f.agent) for f in summary.findings} == {("TC-5", "agent_2")}
    with Trainer(CumulativeNan, RandomAgent(seed=1), validation=None) as trainer:
        assert trainer.run(episodes=1, seed=0).findings == ()  # nothing asks last() then
