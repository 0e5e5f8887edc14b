"""DET-3 sees an env that draws from numpy's (or ``random``'s) global generator.

DET-3 warns when two seeds give identical episodes and the env has randomness a seed should
drive; the check looked only for a generator the env holds. A red team's env drawing its noise
from ``np.random``, re-seeded with a constant in every reset, holds none: ``--strict`` passed it,
DET-3 "not exercised: the env holds no random generator". The env's child now watches both
global generators around every reset; an env that draws from one is exercised (and fails).
Seeding one without drawing is no draw: an env with nothing random in it keeps its skip.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from marlspec.conformance import check_env

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

ENV = f"""
import random, sys
import numpy as np
sys.path.insert(0, {str(ENVS)!r})
from mutants import GlobalRngFixedSeed
from reference import ReferenceEnv


class PythonRandomFixedSeed(GlobalRngFixedSeed):
    def reseed(self, seed):
        random.seed(1234)

    def noise(self):
        return random.uniform(-1, 1)


class DrawsOnlyInSteps(GlobalRngFixedSeed):
    def noise(self):
        return np.random.uniform(-1, 1) if self.t else 0.0


class GlobalRngSeededFromReset(GlobalRngFixedSeed):  # correct: the seed drives the noise
    def reseed(self, seed):
        np.random.seed(seed)


class SeedsButNothingRandom(GlobalRngFixedSeed):  # seeds np.random, draws nothing
    def reseed(self, seed):
        np.random.seed(seed)

    def noise(self):
        return 0.0
"""


@pytest.fixture
def env_file(tmp_path: Path) -> str:
    (tmp_path / "global_rng.py").write_text(ENV, encoding="utf-8")
    return f"{tmp_path / 'global_rng.py'}:"


def det_3(report: Any) -> tuple[str, str]:
    row = next(c for c in report.to_json()["checks"] if c["name"] == "DET-3")
    return row["status"], row["detail"]


def test_an_env_reseeding_numpys_global_generator_with_a_constant_fails_det_3():
    report = check_env(f"{ENVS / 'mutants.py'}:GlobalRngFixedSeed", strict=True)
    assert {v["clause"] for v in report.to_json()["violations"]} == {"DET-3"}
    (row,) = report.to_json()["violations"]
    assert "np.random" in row["message"]


@pytest.mark.parametrize("name", ["PythonRandomFixedSeed", "DrawsOnlyInSteps"])
def test_an_env_drawing_from_a_global_generator_blind_to_the_seed_fails_det_3(env_file, name):
    report = check_env(env_file + name, strict=True)
    assert {v["clause"] for v in report.to_json()["violations"]} == {"DET-3"}


def test_an_env_seeding_the_global_generator_from_reset_passes_det_3(env_file):
    report = check_env(env_file + "GlobalRngSeededFromReset", strict=True)
    assert report.passed, report.to_json()["violations"]
    assert det_3(report)[0] == "pass"


def test_an_env_that_seeds_the_global_generator_but_draws_nothing_keeps_its_skip(env_file):
    report = check_env(env_file + "SeedsButNothingRandom", strict=True)
    assert report.passed, report.to_json()["violations"]
    assert det_3(report)[0] == "skip"


def test_the_reference_env_and_a_board_game_keep_their_det_3():
    reference = check_env(f"{ENVS / 'reference.py'}:ReferenceEnv", strict=True)
    assert reference.passed
    assert det_3(reference)[0] == "pass"
    board = check_env("pettingzoo.classic.tictactoe_v3", strict=True)
    assert det_3(board)[0] == "skip"


def test_seeding_a_global_generator_is_no_draw_and_drawing_is():
    from marlspec.conformance.global_random import NUMPY, PYTHON, GlobalDraws

    draws = GlobalDraws()
    np.random.seed(3)
    random.seed(3)
    assert draws.look() == ""
    np.random.uniform()  # the global generator: what is watched
    assert draws.look() == NUMPY
    draws = GlobalDraws()
    random.random()
    assert draws.look() == PYTHON
