"""The Discrete actions ``marlspec check`` sends come as Python ints and as numpy ints.

``space.sample()``, PettingZoo's own API test and every numpy policy give ``numpy.int64``; the
check's drawn actions were always Python ints, and only the seeded actions past ``drawn_steps``
(24 steps) were numpy's. A red team's env that cannot take a numpy int (``json.dumps`` of the
joint action, a ``type(a) is int`` check) passed with episodes of 5 steps, and broke at the
first ``env.step({a: space.sample()})`` of its user. The type is drawn per episode (so it
shrinks to the one that fails) and kept by reproducers.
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

from marlspec.conformance.actions import action_strategy
from marlspec.conformance.script import Reproducer

pytestmark = pytest.mark.timeout(300)

ENVS = """
import json
import numpy as np
from reference import ReferenceEnv


class JsonActions(ReferenceEnv):
    "Sends each joint action to its simulator as JSON: a numpy int does not serialize."

    def step(self, actions):
        json.dumps({a: actions[a] for a in actions})
        return super().step(actions)


class TypeCheckedActions(ReferenceEnv):
    def step(self, actions):
        for a, act in actions.items():
            if type(act) is not int:
                raise TypeError(f"action of {a} must be an int, got {type(act).__name__}")
        return super().step(actions)


class NumpyOnlyActions(ReferenceEnv):
    def step(self, actions):
        for a, act in actions.items():
            if not isinstance(act, np.integer):
                raise TypeError(f"action of {a} must be a numpy int, got {type(act).__name__}")
        return super().step(actions)
"""


@pytest.fixture(scope="module")
def envs(tmp_path_factory: pytest.TempPathFactory):
    from corpus import CORPUS

    where = tmp_path_factory.mktemp("action_types")
    (where / "typed.py").write_text(
        f"import sys\nsys.path.insert(0, {str(CORPUS)!r})\n" + textwrap.dedent(ENVS),
        encoding="utf-8",
    )
    return where


@pytest.mark.parametrize("name", ["JsonActions", "TypeCheckedActions", "NumpyOnlyActions"])
def test_an_env_that_takes_only_one_int_type_fails_and_its_reproducer_replays(envs, tmp_path, name):
    repro = tmp_path / f"{name}.json"
    out = marlspec("check", f"typed.py:{name}", "--json", "-", "--save-repro", str(repro), cwd=envs)
    assert out.returncode == 1, out.stderr[-2000:]  # JsonActions, TypeCheckedActions: exit 0
    assert {v["clause"] for v in json.loads(out.stdout)["violations"]} == {"EXC-1"}
    again = marlspec(
        "check", f"typed.py:{name}", "--replay-repro", str(repro), "--json", "-", cwd=envs
    )
    assert again.returncode == 1, again.stderr[-2000:]
    assert "EXC-1" in {v["clause"] for v in json.loads(again.stdout)["violations"]}


@pytest.mark.parametrize(
    "space",
    [
        spaces.Discrete(5),
        spaces.Discrete(3, start=-2),
        spaces.Discrete(2**62, start=2**62),
        spaces.Dict({"move": spaces.Discrete(4), "fire": spaces.Discrete(2)}),
    ],
    ids=repr,
)
@settings(max_examples=30, deadline=None)
@given(data=st.data())
def test_numpy_drawn_discrete_actions_are_the_type_sample_gives(space, data):
    action = data.draw(action_strategy(space, numpy=True))
    sampled = space.sample()
    assert space.contains(action)
    if isinstance(space, spaces.Dict):
        assert {k: type(v) for k, v in action.items()} == {k: type(v) for k, v in sampled.items()}
    else:
        assert type(action) is type(sampled)
    plain = data.draw(action_strategy(space))
    leaves = plain.values() if isinstance(plain, dict) else [plain]
    assert all(type(v) is int for v in leaves)


def test_a_reproducer_keeps_each_actions_type_and_an_old_file_still_loads():
    repro = Reproducer("t:Env", 0, (({"a": 1, "b": np.int64(2)},),), "EXC-1", 300)
    back = Reproducer.from_json(json.loads(json.dumps(repro.to_json())))
    joint = back.episodes[0][0]
    assert (type(joint["a"]), type(joint["b"])) == (int, np.int64)
    old = {  # a file written before the drawn actions had numpy ints
        "format": "marlspec-reproducer/1",
        "target": "t:Env",
        "clause": "EXC-1",
        "seed": 3,
        "max_steps": 300,
        "episodes": [[{"agent_0": 0, "agent_1": 2}]],
    }
    assert Reproducer.from_json(old).episodes == (({"agent_0": 0, "agent_1": 2},),)
