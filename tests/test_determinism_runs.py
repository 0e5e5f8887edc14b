"""The determinism runs of ``marlspec check`` are validated like the search's runs.

Those runs reset one instance more often than any run of the search (instance B eight times in
the quick profile, a search run's instance twice), and ran with no validators: a red team's env
whose rewards go NaN from an instance's fifth reset passed, and from its third reset failed only
as DET-2, "rewards differ", never saying the reward is NaN. Now every finding of those runs is
reported (TC-5 here), marked with the run it came from, and its reproducer replays those runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from marlspec.conformance import check_env, replay_reproducer

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"
NAN_FROM_FIFTH = f"{ENVS / 'mutants.py'}:NanFromFifthReset"

ENV = f"""
import sys
sys.path.insert(0, {str(ENVS)!r})
from mutants import NanFromFifthReset
from reference import ReferenceEnv


class NanFromThirdReset(NanFromFifthReset):
    nan_from = 3


class ListInfoFromFifthReset(NanFromFifthReset):
    def step(self, actions):
        obs, rewards, terms, truncs, infos = ReferenceEnv.step(self, actions)
        if self.resets >= self.nan_from:
            infos = {{a: [] for a in infos}}
        return obs, rewards, terms, truncs, infos
"""


@pytest.fixture
def env_file(tmp_path: Path) -> Path:
    path = tmp_path / "resets.py"
    path.write_text(ENV, encoding="utf-8")
    return path


def violations(report: Any) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for row in report.to_json()["violations"]:
        out.setdefault(row["clause"], []).append(row)
    return out


def test_a_nan_reward_only_the_determinism_runs_meet_is_tc_5():
    report = check_env(NAN_FROM_FIFTH)
    assert not report.passed
    found = violations(report)
    assert set(found) == {"TC-5"}
    assert "determinism runs" in found["TC-5"][0]["message"]


def test_a_nan_reward_that_breaks_det_2_is_named_too(env_file):
    found = violations(check_env(f"{env_file}:NanFromThirdReset"))
    assert {"TC-5", "DET-2"} <= set(found)


def test_an_api_finding_of_the_child_in_the_determinism_runs_is_reported(env_file):
    found = violations(check_env(f"{env_file}:ListInfoFromFifthReset"))
    assert set(found) == {"API-4"}


def test_the_reproducer_of_such_a_finding_replays_it():
    report = check_env(NAN_FROM_FIFTH)
    repro = report.reproducers["TC-5"]
    assert repro.clause == "TC-5"
    again = replay_reproducer(repro)
    assert "TC-5" in violations(again)


def test_the_reproducer_replayed_against_a_fixed_env_passes():
    repro = check_env(NAN_FROM_FIFTH).reproducers["TC-5"]
    fixed = replay_reproducer(
        type(repro)(f"{ENVS / 'reference.py'}:ReferenceEnv", repro.seed, repro.episodes, "TC-5")
    )
    assert fixed.passed, fixed.to_json()["violations"]


def test_a_correct_env_still_passes_with_its_determinism_runs_validated():
    report = check_env(f"{ENVS / 'reference.py'}:ReferenceEnv")
    assert report.passed
    assert report.to_json()["warnings"] == []
    assert report.meta["coverage"]["determinism"] is True
