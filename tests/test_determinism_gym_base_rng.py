"""DET-3 and the generator Gymnasium's own ``Env.reset(seed=...)`` puts on every env.

Gymnasium's docs (and its env checker) ask every env to call ``super().reset(seed=seed)``, which
sets ``_np_random``. A deterministic env that does so as boilerplate and never draws from it
gave the same episodes under every seed "yet holds a random generator": a DET-3 warning, and
a FAIL under ``--strict``, for a correct env. That generator counts only once the env drew from
it (or seeded it otherwise); a generator of the env's own still counts (the corpus's
``SeedBlind``), and so does one the env re-seeds with a constant.
"""

from __future__ import annotations

import pytest

from marlspec.conformance import Profile, check_env

ENVS = '''
import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Corridor(gym.Env):
    """A deterministic corridor: walk right to the end. Calls super().reset(seed=seed)."""

    def __init__(self):
        self.observation_space = spaces.Box(0.0, 10.0, (1,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.x = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0
        return np.array([self.x], np.float32), {}

    def step(self, action):
        if self.x is None:
            raise RuntimeError("reset() first")
        self.x = min(self.x + int(action), 10)
        done = self.x == 10
        return np.array([self.x], np.float32), float(done), done, False, {}


class CorridorWithOwnUnusedRng(Corridor):
    """Holds a generator of its own, seeded from reset, never drawn from (SeedBlind's bug)."""

    def reset(self, *, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        return super().reset(seed=seed, options=options)


class NoisyCorridorSeededWithAConstant(Corridor):
    """Draws its start from np_random, but re-seeds it with 42 whatever the seed."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=42)
        self.x = int(self.np_random.integers(0, 3))
        return np.array([self.x], np.float32), {}


class NoisyCorridor(Corridor):
    """Draws its start from np_random, seeded from reset: seeds matter."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = int(self.np_random.integers(0, 3))
        return np.array([self.x], np.float32), {}
'''

SMALL = Profile(examples=2, episodes=2, max_steps=30, drawn_steps=10, det_episodes=2)


@pytest.fixture(scope="module")
def envs(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("gym_base_rng") / "corridors.py"
    path.write_text(ENVS, encoding="utf-8")
    return str(path)


def _det3(envs: str, name: str) -> tuple[str, set[str]]:
    report = check_env(f"{envs}:{name}", profile=SMALL, seed=0, strict=True)
    return report.verdict, {f.clause for f in report.findings}


def test_a_deterministic_env_that_seeds_gymnasiums_generator_is_not_warned(envs: str) -> None:
    verdict, clauses = _det3(envs, "Corridor")
    assert "DET-3" not in clauses
    assert verdict == "pass"


@pytest.mark.parametrize("name", ["CorridorWithOwnUnusedRng", "NoisyCorridorSeededWithAConstant"])
def test_an_own_generator_or_one_seeded_with_a_constant_is_still_det_3(
    envs: str, name: str
) -> None:
    verdict, clauses = _det3(envs, name)
    assert "DET-3" in clauses
    assert verdict == "fail"


def test_an_env_drawing_from_gymnasiums_generator_seeded_from_reset_passes(envs: str) -> None:
    verdict, clauses = _det3(envs, "NoisyCorridor")
    assert "DET-3" not in clauses
    assert verdict == "pass"
