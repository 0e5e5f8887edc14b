"""Nondeterminism the determinism runs of ``marlspec check`` once missed (DET-1).

A red team passed envs that break DET-1: one random only on one action (the runs replayed the
search's first passing script, which Hypothesis draws all zeros), and one whose infos hold values
of its own class that change from run to run (each crossed as a placeholder, all equal). Each now
fails DET-1; the reference env still passes. (A third, whose episodes depend on the order of a set
of agent names, still passes: every determinism run shares one process, so one hash seed; see
docs/check.md.)
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_run import marlspec

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

ENV = f"""
import random, sys
from dataclasses import dataclass
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv

_noise = random.Random()  # never seeded


class RandomOnAction2(ReferenceEnv):
    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        for agent in rewards:
            if actions[agent] == 2:
                rewards[agent] += _noise.random()
        return obs, rewards, terms, truncs, infos


@dataclass
class Distance:
    metres: int


class OwnInfo(ReferenceEnv):
    def step(self, actions):
        obs, rewards, terms, truncs, infos = super().step(actions)
        drawn = {{a: {{"d": Distance(_noise.randint(0, 10**9))}} for a in infos}}
        return obs, rewards, terms, truncs, drawn
"""


@pytest.fixture
def env_file(tmp_path: Path) -> Path:
    path = tmp_path / "nondeterministic.py"
    path.write_text(ENV, encoding="utf-8")
    return path


@pytest.mark.parametrize("name", ["RandomOnAction2", "OwnInfo"])
def test_an_env_nondeterministic_in_a_way_once_missed_fails_det_1(env_file, tmp_path, name):
    out = marlspec("check", f"{env_file}:{name}", "--json", "-", cwd=tmp_path)
    assert out.returncode == 1, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert "DET-1" in {v["clause"] for v in report["violations"]}, report["violations"]


def test_the_reference_env_still_passes_its_determinism_runs(tmp_path):
    out = marlspec("check", f"{ENVS / 'reference.py'}:ReferenceEnv", "--json", "-", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["verdict"] == "pass"
    assert report["coverage"]["determinism"] is True
