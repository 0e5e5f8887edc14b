"""PettingZoo Parallel, AEC and Gymnasium envs all run through the same trainer."""

from __future__ import annotations

import gymnasium
import pytest
from corpus import ReferenceAecEnv, ReferenceEnv
from mutants_aec import ShortLast
from pettingzoo.classic import rps_v2, tictactoe_v3
from pettingzoo.utils.conversions import parallel_to_aec

from marlspec import Callback, RandomAgent, Trainer
from marlspec.envs import GYM_AGENT, env_kind


class Steps(Callback):
    def __init__(self):
        self.steps = []

    def after_step(self, data):
        self.steps.append(data)


def run(env, episodes=2):
    spy = Steps()
    with Trainer(env, RandomAgent(seed=4), [spy]) as trainer:
        summary = trainer.run(episodes=episodes, seed=0)
    return summary, spy.steps


def test_env_kinds_are_recognised():
    assert env_kind(ReferenceEnv()) == "parallel"
    assert env_kind(tictactoe_v3.env()) == "aec"
    assert env_kind(gymnasium.make("CartPole-v1")) == "gymnasium"


def test_an_aec_step_is_one_turn_of_the_agent_on_turn():
    summary, steps = run(tictactoe_v3.env())
    assert summary.ok
    assert all(len(s.agents) == 1 for s in steps)
    players = [s.agents[0] for s in steps if s.episode == 0]
    assert players[:2] == ["player_1", "player_2"]


def test_the_aec_adapter_takes_dead_steps_itself_and_rewards_both_players():
    summary, steps = run(tictactoe_v3.env(), episodes=3)
    for episode in range(3):
        last = [s for s in steps if s.episode == episode][-1]
        assert set(last.rewards) == {"player_1", "player_2"}
        assert last.next_agents == ()
        assert summary.returns[episode]["player_1"] == -summary.returns[episode]["player_2"]


def test_action_masks_in_observations_are_honoured():
    _, steps = run(tictactoe_v3.env(), episodes=3)
    for s in steps:
        agent = s.agents[0]
        assert s.observations[agent]["action_mask"][s.actions[agent]] == 1


def test_a_parallel_env_converted_to_aec_by_pettingzoo_runs_through_the_aec_adapter():
    summary, _steps = run(parallel_to_aec(ReferenceEnv()))
    assert summary.ok
    assert summary.steps > 0


def test_a_real_pettingzoo_parallel_env_passes_the_validators():
    summary, _ = run(rps_v2.parallel_env(max_cycles=20))
    assert summary.ok
    assert summary.steps == 40


def test_a_gymnasium_env_is_one_agent():
    summary, steps = run(gymnasium.make("CartPole-v1"))
    assert summary.ok
    assert {s.agents for s in steps} == {(GYM_AGENT,)}
    assert steps[-1].done(GYM_AGENT)


class ParallelStateRaises(ReferenceEnv):
    def state(self):
        if self.t >= 1:
            raise AttributeError("'NoneType' object has no attribute 'position'")
        return super().state()


class AecStateRaises(ReferenceAecEnv):
    def state(self):
        if self.turns >= 1:
            raise AttributeError("'NoneType' object has no attribute 'position'")
        return super().state()


@pytest.mark.parametrize("env", [ParallelStateRaises, AecStateRaises], ids=["parallel", "aec"])
def test_an_exception_raised_by_state_is_reported_as_raised_by_state(env):
    with Trainer(env(), RandomAgent(seed=4), validation="collect") as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    exc = [f for f in summary.findings if f.clause == "EXC-1"]
    assert len(exc) == 1, summary.findings
    assert "env.state()" in exc[0].message, exc[0].message


@pytest.mark.parametrize("env_cls", [ReferenceAecEnv, tictactoe_v3.env])
def test_an_aec_env_whose_last_gives_the_five_values_is_not_flagged(env_cls):
    summary = Trainer(env_cls(), RandomAgent(seed=0), validation="collect").run(
        episodes=2, seed=0, raise_on_failure=False
    )
    assert "API-1" not in {f.clause for f in summary.findings}


def test_an_aec_env_whose_last_returns_four_values_fails_api_1_when_validating():
    summary = Trainer(ShortLast(), RandomAgent(seed=0), validation="collect").run(
        episodes=1, seed=0, raise_on_failure=False
    )
    (finding,) = [f for f in summary.findings if f.clause == "API-1"]
    assert "last() must return (observation, reward, termination, truncation, info)" in (
        finding.message
    )
    assert "tuple of length 4" in finding.message
    # without validation nothing asks last(): the trainer itself never unpacks it
    quiet = Trainer(ShortLast(), RandomAgent(seed=0), validation=None).run(episodes=1, seed=0)
    assert quiet.steps > 0


class _Unobserved(ReferenceEnv):
    """Drops a live agent's observation or info at one call (``when``: reset or step 2)."""

    def __init__(self, part: str, when: str) -> None:
        super().__init__()
        self.part, self.when = part, when

    def _drop(self, obs: dict, infos: dict) -> None:
        (obs if self.part == "observation" else infos).pop("agent_1")

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed=seed, options=options)
        if self.when == "reset":
            self._drop(obs, infos)
        return obs, infos

    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        if self.when == "step" and self.t == 2 and "agent_1" in self.agents:
            self._drop(obs, infos)
        return obs, rewards, terms, truncs, infos


@pytest.mark.parametrize("validation", ["strict", None])
@pytest.mark.parametrize("when", ["reset", "step"])
@pytest.mark.parametrize("part", ["observation", "info"])
def test_a_live_agent_without_an_observation_or_info_fails_api_3(
    part: str, when: str, validation: str | None
) -> None:
    # API-3 is checked agent by agent in every mode: the message names the part and the agent
    with Trainer(_Unobserved(part, when), RandomAgent(seed=0), validation=validation) as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    findings = [f for f in summary.findings if f.clause == "API-3"]
    assert len(findings) == 1, summary.findings
    assert findings[0].agent == "agent_1"
    assert f"returned no {part} for live agent 'agent_1'" in findings[0].message
    assert (when + "()") in findings[0].message
