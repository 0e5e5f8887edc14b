"""``marlspec check --max-steps/--episodes``: reach what the profile's episodes end before."""

from __future__ import annotations

import json

from cli_run import marlspec

LATE_END = '''
import functools
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class LateEnd(ParallelEnv):
    """Correct: two agents, every episode terminates at step 320 (past the quick profile's 300)."""

    metadata = {"name": "late_end_v0"}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []
        self.t = 0

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(0.0, 1000.0, shape=(1,), dtype=np.float32)

    @functools.cache
    def action_space(self, agent):
        return spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return {a: np.zeros(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        obs = {a: np.full(1, self.t, np.float32) for a in self.agents}
        terms = dict.fromkeys(self.agents, self.t >= 320)
        self.agents = [] if self.t >= 320 else self.agents
        return obs, dict.fromkeys(obs, 0.0), terms, dict.fromkeys(obs, False), {a: {} for a in obs}
'''


def check(tmp_path, *extra):
    env = tmp_path / "late_end.py"
    env.write_text(LATE_END)
    report = tmp_path / "report.json"
    out = marlspec("check", f"{env}:LateEnd", "--json", str(report), *extra, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(report.read_text())


def test_the_quick_profile_does_not_reach_a_late_termination_and_says_so(tmp_path):
    report = check(tmp_path)
    assert report["verdict"] == "pass"
    assert report["coverage"]["termination"] is False
    assert report["profile"]["max_steps"] == 300


def test_longer_episodes_on_demand_reach_it(tmp_path):
    report = check(tmp_path, "--max-steps", "400", "--episodes", "1")
    assert report["verdict"] == "pass"
    assert report["coverage"]["termination"] is True
    assert report["coverage"]["episode_end"] is True
    assert (report["profile"]["max_steps"], report["profile"]["episodes"]) == (400, 1)


def test_the_step_limit_must_be_a_positive_integer(tmp_path):
    out = marlspec("check", "marlspec.envs.rendezvous:RendezvousEnv", "--max-steps", "0")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
