"""TC-7 for a buffer the env rewrites while resetting.

At a reset (once the env's ``reset()`` returned) the probe compares what the previous episode
returned before it forgets the episode. The corpus mutant ``ClearsOnReset`` proves the check's
path through the CLI.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
import pytest
from corpus import ReferenceAecEnv, ReferenceEnv

from marlspec import RandomAgent, Trainer
from marlspec.checks import FindingLog, Mode
from marlspec.contracts.frozen import freeze_mapping
from marlspec.envs import IntegrityProbe
from marlspec.envs.base import WindowedIntegrityProbe
from marlspec.errors import ContractViolation

ReferenceGymEnv = importlib.import_module("reference_gym").ReferenceGymEnv  # beside corpus's


def _probe(depth: int, log: FindingLog) -> IntegrityProbe:
    return IntegrityProbe(log) if depth == 1 else WindowedIntegrityProbe(log, depth)


def _hand(probe: IntegrityProbe, observations: dict[str, Any]) -> None:
    """What an adapter does with one outcome's observations."""
    probe.received(observations, freeze_mapping(observations))


def _tc7(log: FindingLog) -> list[str]:
    return [f.message for f in log.findings if f.clause == "TC-7"]


@pytest.mark.parametrize("depth", [1, 4])
def test_a_reset_that_clears_the_last_observations_in_place_fails_tc7(depth: int) -> None:
    # a red team's frame stack: every step returns a new array, but reset() zeroes the ones it
    # returned last (the previous episode's final observations) in place: certified, the probe
    # forgot them at the reset without comparing
    log = FindingLog(Mode.COLLECT)
    probe = _probe(depth, log)
    probe.reset()
    kept = {"a": np.ones(3, np.float32), "b": np.ones(3, np.float32)}
    _hand(probe, kept)
    kept["a"].fill(0.0)  # the env's reset()
    probe.reset()
    _hand(probe, {"a": np.zeros(3, np.float32), "b": np.zeros(3, np.float32)})
    assert [(f.clause, f.agent) for f in log.findings] == [("TC-7", "a")]
    assert "it returned one call earlier, in reset()" in _tc7(log)[0]


def test_a_reset_that_rewrites_a_buffer_within_the_window_is_found_once() -> None:
    # the same array handed out at each of the last two calls, rewritten by reset(): one finding
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    probe.reset()
    buffer = np.ones(3)
    for _ in range(3):
        _hand(probe, {"a": buffer})
    buffer[:] = 7.0
    probe.reset()
    assert len(_tc7(log)) == 1


class ClearsOnReset(ReferenceEnv):
    def reset(self, seed: int | None = None, options: Any = None) -> Any:
        for kept in getattr(self, "returned", {}).values():
            kept.fill(0.0)
        obs, infos = super().reset(seed, options)
        self.returned = dict(obs)
        return obs, infos

    def step(self, actions: Any) -> Any:
        result = super().step(actions)
        self.returned.update(result[0])
        return result


class AecClearsOnReset(ReferenceAecEnv):
    def reset(self, seed: int | None = None, options: Any = None) -> None:
        for kept in getattr(self, "returned", {}).values():
            kept.fill(0.0)
        super().reset(seed, options)
        self.returned: dict[str, np.ndarray] = {}

    def observe(self, agent: str) -> np.ndarray:
        seen = super().observe(agent)
        self.returned[agent] = seen
        return seen


class GymClearsOnReset(ReferenceGymEnv):
    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        if hasattr(self, "returned"):
            self.returned.fill(0.0)
        obs, info = super().reset(seed=seed, options=options)
        self.returned = obs
        return obs, info

    def step(self, action: Any) -> Any:
        result = super().step(action)
        self.returned = result[0]
        return result


@pytest.mark.parametrize("env", [ClearsOnReset, AecClearsOnReset, GymClearsOnReset])
def test_each_adapter_compares_before_the_probe_forgets_the_episode(env: Any) -> None:
    with (
        Trainer(env, RandomAgent(seed=0)) as trainer,  # strict
        pytest.raises(ContractViolation) as caught,
    ):
        trainer.run(episodes=2, seed=0)
    assert caught.value.clause == "TC-7"
    assert "in reset()" in caught.value.findings[0].message
