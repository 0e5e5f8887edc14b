"""Single-bug mutants of ``ReferenceGymEnv``: each must fail with exactly its ``CLAUSE``.

These cover what the Gymnasium adapter checks of a single-agent env's returns, and a few
clauses again through it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from reference_gym import ReferenceGymEnv


class OldGymStep(ReferenceGymEnv):
    """API-1: step returns (obs, reward, done, info), the old Gym API."""

    CLAUSE = "API-1"

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated or truncated, info


class NoneInfo(ReferenceGymEnv):
    """API-4: step returns None as its info."""

    CLAUSE = "API-4"

    def step(self, action):
        obs, reward, terminated, truncated, _info = super().step(action)
        return obs, reward, terminated, truncated, None


class IntTerminated(ReferenceGymEnv):
    """API-5: terminated is returned as a 0/1 int."""

    CLAUSE = "API-5"

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, int(terminated), truncated, info


class InfiniteReward(ReferenceGymEnv):
    """TC-5: reward -inf when the walker reaches its goal."""

    CLAUSE = "TC-5"

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, -np.inf if terminated else reward, terminated, truncated, info


class WrongShape(ReferenceGymEnv):
    """SP-1: the observation has 3 entries for a (2,) space."""

    CLAUSE = "SP-1"

    def observe(self):
        return np.append(super().observe(), np.float32(0.0))


class SharedBuffer(ReferenceGymEnv):
    """TC-7: one observation array, rewritten in place by every step."""

    CLAUSE = "TC-7"

    def observe(self):
        fresh = super().observe()
        buf = self.__dict__.setdefault("buffer", fresh)
        buf[:] = fresh
        return buf


class GlobalRandom(ReferenceGymEnv):
    """DET-1: the noise comes from an unseeded generator instead of self.np_random."""

    CLAUSE = "DET-1"

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        self.unseeded = np.random.default_rng()
        return obs, info

    def step(self, action):
        _obs, reward, terminated, truncated, info = super().step(action)
        self.position += float(self.unseeded.uniform(-0.1, 0.1))
        return self.observe(), reward, terminated, truncated, info


class ResetRaises(ReferenceGymEnv):
    """EXC-1: reset raises on the second episode."""

    CLAUSE = "EXC-1"

    def reset(self, *, seed=None, options=None):
        self.resets = getattr(self, "resets", 0) + 1
        if self.resets == 2:
            raise RuntimeError("simulated failure in the second reset")
        return super().reset(seed=seed, options=options)


class StepsBeforeResetGym(ReferenceGymEnv):
    """API-7 (SHOULD): step() before reset() returns a made-up transition instead of raising."""

    CLAUSE = "API-7"

    def step(self, action):
        self.started = True
        return super().step(action)


GYM_MUTANTS: tuple[type[Any], ...] = (
    OldGymStep, NoneInfo, IntTerminated, InfiniteReward, WrongShape, SharedBuffer,
    GlobalRandom, ResetRaises, StepsBeforeResetGym,
)
