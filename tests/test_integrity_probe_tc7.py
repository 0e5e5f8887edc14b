"""TC-7 for a buffer the env rewrites while resetting, and for a ring of more buffers than the
probe's window.

At a reset (once the env's ``reset()`` returned) the probe compares what the previous episode
returned before it forgets the episode; the check's :class:`WindowedIntegrityProbe` also
remembers the plain arrays of the episode past its window and compares one handed out again
with its copy from when it was handed out before. The corpus mutant ``ClearsOnReset`` proves
the check's path through the CLI.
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
from marlspec.envs.probe import SEEN_BYTES, SEEN_PER_AGENT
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


def test_a_reset_that_rewrites_an_array_returned_before_the_window_fails_tc7() -> None:
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    probe.reset()
    first = np.ones(3)
    _hand(probe, {"a": first})
    for t in range(6):
        _hand(probe, {"a": np.full(3, float(t))})
    first[:] = 0.0  # rewritten 7 calls after it was returned, by reset()
    probe.reset()
    assert _tc7(log) == [
        "the env changed the observation of 'a' it returned 7 calls earlier, in reset() (a "
        "reused buffer); return a fresh array (obs.copy()) each step"
    ]


def _ring(probe: IntegrityProbe, size: int, calls: int) -> None:
    """An env that hands out ``size`` preallocated arrays round-robin, each rewritten in place
    when its turn comes again."""
    ring = [np.zeros(3, np.float32) for _ in range(size)]
    probe.reset()
    for t in range(calls):
        buffer = ring[t % size]
        buffer[:] = [t, 0.0, t * 0.5]
        _hand(probe, {"a": buffer})


@pytest.mark.parametrize("size", [5, 8, 20])
def test_a_ring_of_more_buffers_than_the_window_fails_tc7_when_a_buffer_comes_back(
    size: int,
) -> None:
    # a red team's 8 preallocated arrays reused round-robin passed: the window compares only
    # the 4 outcomes before
    log = FindingLog(Mode.COLLECT)
    _ring(WindowedIntegrityProbe(log, 4), size, calls=size + 3)
    found = _tc7(log)
    assert len(found) == 3  # each buffer handed out again
    assert all(f"it returned {size} calls earlier: it returned that very array" in m for m in found)


@pytest.mark.parametrize("size", [2, 3, 4])
def test_a_ring_within_the_window_is_found_by_the_window_alone(size: int) -> None:
    log = FindingLog(Mode.COLLECT)
    _ring(WindowedIntegrityProbe(log, 4), size, calls=size + 3)
    found = _tc7(log)
    assert len(found) == 3
    assert not any("that very array" in m for m in found)


def test_an_array_handed_out_again_unchanged_is_no_finding() -> None:
    # a correct env may return one constant array each step (a static map it never writes)
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    probe.reset()
    static = np.arange(3.0)
    others = [np.full(2, float(t)) for t in range(SEEN_PER_AGENT * 2)]
    for t, other in enumerate(others):
        _hand(probe, {"map": static, "b": other} if t % 7 == 0 else {"b": other})
    probe.reset()
    assert log.findings == []


def test_the_remembered_arrays_are_capped_per_agent_and_forgotten_at_a_reset() -> None:
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    probe.reset()
    kept = []  # a correct env that keeps every array it returned: all are copied and compared
    for t in range(SEEN_PER_AGENT * 3):
        kept.append({"a": np.full(2, float(t)), "b": np.full(2, -float(t))})
        _hand(probe, kept[-1])
    assert len(probe._seen) == 2 * SEEN_PER_AGENT
    probe.reset()
    assert (probe._seen, probe._seen_bytes) == ({}, 0)
    assert log.findings == []


def test_views_of_big_arrays_are_remembered_by_the_memory_they_hold() -> None:
    """A view holds the whole array it looks into: each step's observation ``big[0, :3]`` of a
    fresh 4 MB array was counted as 24 bytes, and 64 per agent kept 2 GB alive (8 agents, the
    check 4x slower)."""
    import weakref

    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, 4)
    probe.reset()
    bases = []
    for _ in range(40):
        big = np.zeros((1024, 512))  # 4 MiB
        bases.append(weakref.ref(big))
        _hand(probe, {"a": big[0, :3]})
        del big
    alive = sum(ref() is not None for ref in bases)
    assert alive <= SEEN_BYTES // (4 << 20) + 6, alive  # the cap, and the window's four
    assert log.findings == []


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
