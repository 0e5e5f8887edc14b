"""Infos that cannot cross a process boundary (a lambda, a lock, a generator).

PettingZoo lets an info hold anything, and a trainer in the env's own process never notices;
``marlspec check`` runs the env in a child, whose answers are pickled. Such an env is correct:
it passes, and the values that cannot be sent arrive as :class:`Unpicklable` placeholders
naming their type, the rest of the info intact.
"""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

from marlspec import RandomAgent, Trainer
from marlspec.checks.compare import values_equal
from marlspec.conformance import EnvHost, Unpicklable
from marlspec.conformance.transfer import transferable, transferable_bytes
from marlspec.contracts.frozen import ReadOnlyDict, freeze

ROOT = Path(__file__).resolve().parent.parent

ENV = '''
import sys
import threading

sys.path.insert(0, {envs!r})
from reference import ReferenceEnv

LOCK = threading.Lock()


def _scale(x):
    return 2 * x


class Pose:
    def __init__(self, x):
        self.x = x


class OddInfos(ReferenceEnv):
    """ReferenceEnv whose infos hold a lambda, a lock and a generator next to plain values."""

    def _infos(self, agents):
        return {{
            a: {{
                "t": self.t,
                "scale": lambda x: x,
                "named": _scale,
                "pose": Pose(self.t),
                "lock": LOCK,
                "pending": (i for i in range(3)),
                "nested": {{"ok": [1, 2], "cb": lambda: None}},
            }}
            for a in agents
        }}

    def reset(self, seed=None, options=None):
        observations, _ = super().reset(seed, options)
        return observations, self._infos(self.agents)

    def step(self, actions):
        obs, rewards, terms, truncs, _ = self.outcome(actions)
        infos = self._infos(self.agents)
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos
'''


@pytest.fixture(scope="module")
def env_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("envs") / "odd_infos.py"
    path.write_text(textwrap.dedent(ENV.format(envs=str(ROOT / "conformance" / "envs"))))
    return path


def test_the_env_passes_marlspec_check(env_file):
    result = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{env_file}:OddInfos", "--json", "-"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    report = json.loads(result.stdout)
    assert [v["clause"] for v in report["violations"]] == []
    assert report["verdict"] == "pass"
    assert result.returncode == 0


def test_unpicklable_values_arrive_as_placeholders_and_the_rest_intact(env_file):
    with EnvHost(f"{env_file}:OddInfos", timeout=30) as host:
        adapter = host.make()
        outcome = adapter.reset(0, None)
        info = outcome.infos["agent_0"]
        assert info["t"] == 0
        assert info["named"] == Unpicklable("builtins.function")  # of the env's own module
        assert info["pose"].type_name.endswith(".Pose")  # the env's class: not imported here
        assert info["scale"] == Unpicklable("builtins.function")
        assert info["lock"] == Unpicklable("_thread.lock")
        assert info["pending"] == Unpicklable("builtins.generator")
        assert info["nested"]["ok"] == (1, 2)
        assert info["nested"]["cb"] == Unpicklable("builtins.function")
        assert isinstance(info, ReadOnlyDict)
        step = adapter.step({a: 0 for a in outcome.active})
        assert step.infos["agent_0"]["t"] == 1
        adapter.close()


def test_the_envs_own_module_is_never_imported_in_the_checkers_process(env_file, monkeypatch):
    module = env_file.with_name("odd_infos_module.py")
    module.write_text(env_file.read_text())
    monkeypatch.syspath_prepend(str(module.parent))  # importable here: unpickling would import it
    with EnvHost("odd_infos_module:OddInfos", timeout=30) as host:
        adapter = host.make()
        outcome = adapter.reset(0, None)
        adapter.step({a: 0 for a in outcome.active})
        pose = outcome.infos["agent_0"]["pose"]
        adapter.close()
    assert pose.type_name == "odd_infos_module.Pose"
    assert pose.digest != ""  # of what it holds (its x), walked in the env's process
    assert "odd_infos_module" not in sys.modules


def test_the_trainer_keeps_values_that_cannot_be_copied(env_file):
    sys.path.insert(0, str(env_file.parent))
    try:
        from odd_infos import OddInfos
    finally:
        sys.path.remove(str(env_file.parent))
    summary = Trainer(OddInfos, RandomAgent(0), validation="collect").run(
        episodes=1, seed=0, raise_on_failure=False
    )
    assert summary.status.value == "completed", summary.exceptions
    assert summary.findings == ()


def test_only_values_of_safe_modules_cross_the_rest_as_placeholders():
    plain = freeze({"a": np.arange(3), "b": {"c": 1.5}, "d": np.float32(2)})
    assert transferable(plain) is plain
    assert values_equal(pickle.loads(transferable_bytes(plain)), plain)
    odd = freeze({"a": np.arange(3), "lock": threading.Lock(), "gen": (i for i in ())})
    sent = pickle.loads(transferable_bytes(odd))
    assert isinstance(sent, ReadOnlyDict)
    assert np.array_equal(sent["a"], np.arange(3))
    assert sent["lock"] == Unpicklable("_thread.lock")
    assert sent["gen"] == Unpicklable("builtins.generator")
    assert repr(sent["lock"]) == "<unpicklable _thread.lock>"


def test_two_copies_of_one_generator_are_equal_by_their_state_not_their_identity():
    """DET-1 compares what two processes sent: a generator in an env's infos arrives as two
    copies (was: unequal by identity, a correct env failed DET-1 and DET-2)."""
    rng = np.random.default_rng(7)
    rng.random()
    copy = pickle.loads(transferable_bytes(rng))
    assert copy is not rng
    assert values_equal({"noise": rng}, {"noise": copy})
    copy.random()  # one draw on: another state
    assert not values_equal({"noise": rng}, {"noise": copy})
    assert not values_equal(np.random.default_rng(7), np.random.default_rng(8))
    assert not values_equal(np.random.default_rng(7), np.random.Generator(np.random.MT19937(7)))
    assert not values_equal(np.random.default_rng(7), 7)


TORCH_ENV = '''
import gymnasium
import numpy as np
import torch
from gymnasium import spaces


class TensorObservations(gymnasium.Env):
    """A correct env whose observations are fresh float32 torch tensors (VMAS-style)."""

    def __init__(self):
        self.observation_space = spaces.Box(-100.0, 100.0, (2,), np.float32)
        self.action_space = spaces.Discrete(3)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return torch.tensor([0.0, 0.0]), {}

    def step(self, action):
        self.t += 1
        return torch.tensor([float(action), float(self.t)]), 0.0, False, self.t >= 4, {}
'''


def test_tensors_cross_as_arrays_and_compare_as_arrays():
    """A torch tensor crossed as a placeholder (SP-1: "Unpicklable, not in Box") and compared
    unequal to its own copy (its == is elementwise: TC-7 "a reused buffer")."""
    torch = pytest.importorskip("torch")
    tensor = torch.tensor([1.0, float("nan")])
    assert values_equal(tensor, tensor.clone())
    assert not values_equal(tensor, torch.tensor([2.0, float("nan")]))
    assert not values_equal(tensor, np.array([1.0, float("nan")], np.float32))
    sent = pickle.loads(transferable_bytes({"obs": tensor}))["obs"]
    assert type(sent) is np.ndarray
    assert sent.dtype == np.float32
    assert values_equal(sent, np.array([1.0, float("nan")], np.float32))
    # one that needs a gradient refuses np.asarray: detach().cpu() (was a placeholder: SP-1,
    # and a fresh one each step compared unequal to its copy: TC-7 "a reused buffer")
    held = torch.tensor([1.0, 2.0], requires_grad=True)
    assert values_equal(held, held.detach().clone().requires_grad_(True))
    sent = pickle.loads(transferable_bytes(held))
    assert type(sent) is np.ndarray
    assert values_equal(sent, np.array([1.0, 2.0], np.float32))
    ghost = torch.empty(2, device="meta")  # no data at all: a placeholder
    assert isinstance(pickle.loads(transferable_bytes(ghost)), Unpicklable)


def test_an_env_with_tensor_observations_passes_marlspec_check(tmp_path):
    pytest.importorskip("torch")
    path = tmp_path / "tensor_env.py"
    path.write_text(TORCH_ENV)
    run = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{path}:TensorObservations", "--json", "-"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    report = json.loads(run.stdout)
    assert report["violations"] == [], report["violations"]
    assert run.returncode == 0, run.stderr
