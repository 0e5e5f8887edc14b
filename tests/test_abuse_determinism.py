"""Nondeterminism the determinism runs of ``marlspec check`` once missed (DET-1).

A red team passed three envs that break DET-1: one whose episodes depend on the order of a set of
agent names (the per-process hash seed: every determinism run shared one process), one random only
on one action (the runs replayed the search's first passing script, which Hypothesis draws all
zeros), and one whose infos hold values of its own class that change from run to run (each
crossed as a placeholder, all equal). Each now fails DET-1; the reference env still passes.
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


class SetOrder(ReferenceEnv):
    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        offsets = iter(range(len(self.agents)))
        self.offset = {{a: next(offsets) for a in set(self.agents)}}  # the hash seed's order
        return {{a: self.observe(a) for a in self.agents}}, infos

    def observe(self, agent):
        obs = super().observe(agent)
        obs[2] = getattr(self, "offset", {{}}).get(agent, 0) / 10
        return obs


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


# stands for a timer-driven env: a full collection of a heap the checker grew would pause it in
# mid-episode (the Gazebo-style target missed a tick so); it refuses to step unless the child
# froze its heap after building it, so that no full collection scans that heap again
class NeedsAFrozenHeap(ReferenceEnv):

    def step(self, actions):
        import gc

        if gc.get_freeze_count() == 0:
            raise RuntimeError("the heap was not frozen after this instance was built")
        return super().step(actions)
"""


@pytest.fixture
def env_file(tmp_path: Path) -> Path:
    path = tmp_path / "nondeterministic.py"
    path.write_text(ENV, encoding="utf-8")
    return path


@pytest.mark.parametrize("name", ["SetOrder", "RandomOnAction2", "OwnInfo"])
def test_an_env_nondeterministic_in_a_way_once_missed_fails_det_1(env_file, tmp_path, name):
    out = marlspec("check", f"{env_file}:{name}", "--json", "-", cwd=tmp_path)
    assert out.returncode == 1, out.stderr[-2000:]
    report = json.loads(out.stdout)
    det_1 = [v for v in report["violations"] if v["clause"] == "DET-1"]
    assert det_1, report["violations"]
    if name == "SetOrder":
        assert "PYTHONHASHSEED" in det_1[0]["message"]


def test_the_reference_env_still_passes_its_determinism_runs(tmp_path):
    out = marlspec("check", f"{ENVS / 'reference.py'}:ReferenceEnv", "--json", "-", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["verdict"] == "pass"
    assert report["coverage"]["determinism"] is True


def test_the_env_child_freezes_its_heap_after_building_each_instance(env_file, tmp_path):
    out = marlspec("check", f"{env_file}:NeedsAFrozenHeap", "--json", "-", cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert json.loads(out.stdout)["coverage"]["determinism"] is True
