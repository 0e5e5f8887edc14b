"""Spaces of the env's own classes never cross into the checker's process as themselves, and an env
without spaces is never certified."""

from __future__ import annotations

import json

import pytest
from cli_run import marlspec

ENV = '''
import functools
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
print("a banner printed when the env module is imported")


class MyBox(spaces.Box):
    """A subclass of a gymnasium space, defined in the env's own file."""


class Opaque(spaces.Space):
    """A space of its own, subclassing no concrete gymnasium space."""

    def sample(self, mask=None, probability=None):
        return 0

    def contains(self, x):
        return x == 0


class Env(ParallelEnv):
    metadata = {"name": "own_spaces_v0"}
    ACTION = "discrete"

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []
        self.t = 0

    @functools.cache
    def observation_space(self, agent):
        return spaces.Dict({"pos": MyBox(0.0, 9.0, shape=(1,), dtype=np.float32)})

    @functools.cache
    def action_space(self, agent):
        return Opaque() if self.ACTION == "opaque" else spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        obs = {a: {"pos": np.zeros(1, np.float32)} for a in self.agents}
        return obs, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        obs = {a: {"pos": np.full(1, min(self.t, 9), np.float32)} for a in self.agents}
        terms = dict.fromkeys(self.agents, self.t >= 5)
        self.agents = [] if self.t >= 5 else self.agents
        return obs, dict.fromkeys(obs, 0.0), terms, dict.fromkeys(obs, False), {a: {} for a in obs}


class OpaqueEnv(Env):
    ACTION = "opaque"


class NoObservationSpace(Env):
    def observation_space(self, agent):
        return None


class NoActionSpace(Env):
    def action_space(self, agent):
        return None
'''


@pytest.fixture
def env_file(tmp_path):
    path = tmp_path / "own_spaces.py"
    path.write_text(ENV)
    return path


def test_an_env_with_a_subclassed_gymnasium_space_is_checked_as_that_space(env_file, tmp_path):
    out = marlspec("check", f"{env_file}:Env", "--json", "-", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]  # was exit 3: the parent unpickled MyBox
    report = json.loads(out.stdout)  # and the banner never reaches the report stream
    assert report["verdict"] == "pass"


def test_a_space_class_marlspec_cannot_rebuild_is_a_load_error(env_file, tmp_path):
    out = marlspec("check", f"{env_file}:OpaqueEnv", "--json", "-", cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]
    assert out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert "action_space('a')" in line
    assert "Opaque" in line


def test_an_env_without_observation_spaces_fails_sp_1(env_file, tmp_path):
    # a red team's case: None was taken for "nothing to check", and any observation passed
    out = marlspec("check", f"{env_file}:NoObservationSpace", "--json", "-", cwd=tmp_path)
    assert out.returncode == 1, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert {v["clause"] for v in report["violations"]} == {"SP-1"}
    assert "observation_space('a') returned None" in report["violations"][0]["message"]


def test_an_env_without_action_spaces_is_a_load_error_in_one_line(env_file, tmp_path):
    out = marlspec("check", f"{env_file}:NoActionSpace", "--json", "-", cwd=tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]  # was exit 3, an AttributeError
    assert out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert "action_space('a') returned None" in line
