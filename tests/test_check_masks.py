"""Action masks ``marlspec check`` honours, and masks that do not fit their action space.

A mask follows PettingZoo's convention (an ``action_mask`` array of 0/1, one entry per action, in
the observation dict or in the info) or, for a ``MultiDiscrete`` space, gymnasium's (a tuple of
one such array per sub-action). A mask that does not fit is the env's: an API-9 warning naming
the agent, and the check goes on drawing without it. A red team's masks (``None``, one entry
short, a list of legal move ids, a scalar, a torch tensor, gymnasium's tuple) made the check
exit 3, "a bug in marlspec", and a ``MultiDiscrete([3, 3])`` tuple was ignored: the masked moves
sent were refused by the env, a false EXC-1.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest
from cli_run import marlspec
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from marlspec.conformance.actions import action_strategy, fallback_action, read_mask

pytestmark = pytest.mark.timeout(300)

ENVS = """
import functools
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class Base(ParallelEnv):
    metadata = {"name": "masks"}
    act_space = spaces.Discrete(4)
    cycles = 6
    strict = False  # raise on a move the mask forbids (as masked games do)

    def __init__(self):
        self.possible_agents = ["a0", "a1"]
        self.agents = []
        self.t = 0

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(-10.0, 10.0, shape=(2,), dtype=np.float32)

    @functools.cache
    def action_space(self, agent):
        return self.act_space

    def mask(self):
        raise NotImplementedError

    def infos(self):
        return {a: {"action_mask": self.mask()} for a in self.agents}

    def reset(self, seed=None, options=None):
        self.t = 0
        self.agents = list(self.possible_agents)
        return {a: np.zeros(2, np.float32) for a in self.agents}, self.infos()

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() before reset()")
        if self.strict:
            for agent, action in actions.items():
                self.refuse_masked(agent, action)
        self.t += 1
        done = self.t >= self.cycles
        obs = {a: np.full(2, self.t, np.float32) for a in self.agents}
        infos = self.infos()
        out = obs, {a: 1.0 for a in self.agents}, {a: False for a in self.agents}
        out += ({a: done for a in self.agents}, infos)
        if done:
            self.agents = []
        return out

    def refuse_masked(self, agent, action):
        if not self.mask()[int(action)]:
            raise ValueError(f"illegal move {action} for {agent}")


class NoneMask(Base):
    def mask(self):
        return None


class ShortMask(Base):
    def mask(self):
        return np.array([1, 1, 1], np.int8)


class ListOfLegalMoves(Base):
    def mask(self):
        return [0, 2]


class ScalarMask(Base):
    def mask(self):
        return 1


class TwosMask(Base):
    def mask(self):
        return np.array([2, 0, 1, 1], np.int8)


class Handle:
    "A mask object of the env's own class (a torch tensor's fate too): it does not cross."

    def __array__(self, dtype=None, copy=None):
        return np.array([1, 0, 1, 1], dtype=dtype)


class OwnClassMask(Base):
    def mask(self):
        return Handle()


class MultiDiscreteMask(Base):
    "gymnasium's mask of a MultiDiscrete space: one mask per sub-action; masked moves raise."
    act_space = spaces.MultiDiscrete([3, 5])
    strict = True

    def mask(self):
        return (np.array([1, 1, 0], np.int8), np.array([1, 0, 1, 0, 1], np.int8))

    def refuse_masked(self, agent, action):
        if not all(m[int(v)] for m, v in zip(self.mask(), action)):
            raise ValueError(f"illegal move {action} for {agent}")


class MultiDiscreteMaskSquare(MultiDiscreteMask):
    act_space = spaces.MultiDiscrete([3, 3])

    def mask(self):
        return (np.array([1, 1, 0], np.int8), np.array([1, 0, 1], np.int8))


class BoolMaskInObservation(Base):
    "A Dict observation carrying a bool mask; masked moves raise."
    strict = True

    @functools.cache
    def observation_space(self, agent):
        return spaces.Dict({"observation": spaces.Box(-10.0, 10.0, (2,), np.float32),
                            "action_mask": spaces.MultiBinary(4)})

    def mask(self):
        return np.array([False, True, False, True])

    def infos(self):
        return {a: {} for a in self.agents}

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        return self.wrap(obs), infos

    def step(self, actions):
        obs, *rest = super().step(actions)
        return (self.wrap(obs), *rest)

    def wrap(self, obs):
        return {a: {"observation": o, "action_mask": self.mask().astype(np.int8)}
                for a, o in obs.items()}
"""


@pytest.fixture(scope="module")
def envs(tmp_path_factory: pytest.TempPathFactory):
    where = tmp_path_factory.mktemp("masks")
    (where / "masks.py").write_text(textwrap.dedent(ENVS), encoding="utf-8")
    return where


def check(envs, name: str, *extra: str) -> tuple[int, dict, str]:
    out = marlspec("check", f"masks.py:{name}", "--json", "-", *extra, cwd=envs)
    report = json.loads(out.stdout) if out.stdout.strip() else {}
    return out.returncode, report, out.stderr


@pytest.mark.parametrize(
    "name", ["NoneMask", "ShortMask", "ListOfLegalMoves", "ScalarMask", "TwosMask", "OwnClassMask"]
)
def test_a_mask_that_does_not_fit_is_an_api9_warning_and_the_check_goes_on(envs, name):
    code, report, stderr = check(envs, name)
    assert code == 0, stderr[-2000:]  # was 3: TypeError, AssertionError out of the sampler
    assert report["verdict"] == "pass"
    assert report["violations"] == []
    warned = [w for w in report["warnings"] if w["clause"] == "API-9"]
    assert warned, report["warnings"]
    assert warned[0]["agent"] in {"a0", "a1"}
    assert {c["name"]: c["status"] for c in report["checks"]}["API-9"] == "pass"


def test_with_strict_a_mask_that_does_not_fit_fails_and_its_reproducer_replays(envs, tmp_path):
    repro = tmp_path / "short.json"
    code, report, stderr = check(envs, "ShortMask", "--strict", "--save-repro", str(repro))
    assert code == 1, stderr[-2000:]
    assert {v["clause"] for v in report["violations"]} == {"API-9"}
    out = marlspec(
        "check",
        "masks.py:ShortMask",
        "--replay-repro",
        str(repro),
        "--strict",
        "--json",
        "-",
        cwd=envs,
    )
    assert out.returncode == 1, out.stderr[-2000:]
    assert "API-9" in {v["clause"] for v in json.loads(out.stdout)["violations"]}


@pytest.mark.parametrize(
    "name", ["MultiDiscreteMask", "MultiDiscreteMaskSquare", "BoolMaskInObservation"]
)
def test_masks_that_fit_are_honoured(envs, name):
    # MultiDiscreteMask was exit 3 (ValueError), its square twin a false EXC-1: the masked
    # moves sent were the env's to refuse
    code, report, stderr = check(envs, name)
    assert code == 0, stderr[-2000:]
    assert report["violations"] == []
    assert report["warnings"] == []


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_a_multidiscrete_mask_is_drawn_from(data):
    space = spaces.MultiDiscrete([3, 5], start=[1, 0])
    mask = read_mask({}, {"action_mask": ([0, 1, 1], np.array([1, 0, 0, 0, 1]))}, space)
    assert mask.problem is None
    action = data.draw(action_strategy(space, mask.usable))
    assert space.contains(action)
    assert action[0] in (2, 3)
    assert action[1] in (0, 4)
    assert space.contains(fallback_action(space, data.draw(st.integers(0, 99)), mask.usable))


@pytest.mark.parametrize(
    ("raw", "shown"),
    [
        (None, "None"),
        (np.ones(3, np.int8), "3 entries"),
        ([0, 2], "2 entries"),
        (1, "a scalar"),
        (np.array([0.5, 1, 1, 1]), "0 and 1"),
        (np.array(["1", "0", "1", "1"]), "dtype"),
    ],
)
def test_what_does_not_fit_is_said(raw, shown):
    mask = read_mask({}, {"action_mask": raw}, spaces.Discrete(4))
    assert mask.usable is None
    assert mask.problem is not None
    assert shown in mask.problem


def test_no_mask_is_no_problem_and_a_mask_of_another_space_is_ignored():
    assert read_mask({}, {}, spaces.Discrete(4)).problem is None
    box = read_mask({}, {"action_mask": None}, spaces.Box(0, 1, (2,)))
    assert (box.usable, box.problem) == (None, None)
