"""QMIX on input it cannot learn from: one clear error naming what QMIX needs, no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("torch")

from marlspec import EnvSpec, Trainer
from marlspec.agents.qmix import QMIX, QMIXConfig, QMIXInputError, TorchUnavailable
from marlspec.conformance.targets import load_target
from marlspec.envs.references import BoxControl, DictMulti

pytestmark = pytest.mark.timeout(120)

SRC = Path(__file__).resolve().parent.parent / "src"

HOSTILE_ENVS = '''
import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv


class _Two(ParallelEnv):
    metadata = {"name": "two"}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []
        self.t = 0

    def observation_space(self, agent):
        return spaces.Box(0.0, 1.0, (2,), np.float32)

    def action_space(self, agent):
        return spaces.Discrete(3)

    def _infos(self):
        return {a: {} for a in self.agents}

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return {a: np.zeros(2, np.float32) for a in self.agents}, self._infos()

    def step(self, actions):
        self.t += 1
        agents = self.agents
        done = self.t >= 5
        if done:
            self.agents = []
        return (
            {a: np.zeros(2, np.float32) for a in agents},
            {a: 0.0 for a in agents},
            {a: done for a in agents},
            {a: False for a in agents},
            {a: self._infos().get(a, {}) for a in agents},
        )


class MaskForOneAgent(_Two):
    """Offers an action_mask to agent a, none to agent b."""

    def _infos(self):
        return {"a": {"action_mask": np.array([1, 1, 0], np.int8)}, "b": {}}


class GrowingState(_Two):
    """state() has 3 values, then 4 from step 2 on."""

    def state(self):
        return np.zeros(3 if self.t < 2 else 4, np.float32)
'''


@pytest.fixture
def hostile(tmp_path):
    path = tmp_path / "hostile_envs.py"
    path.write_text(HOSTILE_ENVS)
    return lambda name: load_target(f"{path}:{name}")


def spec_of(env) -> EnvSpec:
    agents = tuple(env.possible_agents)
    return EnvSpec(
        agents,
        {a: env.observation_space(a) for a in agents},
        {a: env.action_space(a) for a in agents},
        has_state=callable(getattr(env, "state", None)),
    )


CONFIG = QMIXConfig(learner="sync", rnn_hidden_dim=8, batch_size=2, learning_starts=1)


def run_until_failure(env_class) -> BaseException:
    agent = QMIX(spec_of(env_class()), CONFIG)
    with Trainer(env_class, agent, validation="collect") as trainer:
        summary = trainer.run(episodes=2, seed=0, raise_on_failure=False)
    assert summary.exceptions
    return summary.exceptions[0].error


def test_continuous_actions_are_refused_when_the_agent_is_built():
    with pytest.raises(QMIXInputError, match="Discrete action space"):
        QMIX(spec_of(BoxControl()), CONFIG)


def test_action_spaces_of_different_kinds_are_refused():
    with pytest.raises(QMIXInputError, match="Discrete"):
        QMIX(spec_of(DictMulti()), CONFIG)  # agent_2 has MultiDiscrete actions


def test_a_mask_for_some_agents_but_not_others_names_the_agents_without_one(hostile):
    error = run_until_failure(hostile("MaskForOneAgent"))
    assert isinstance(error, QMIXInputError)
    assert "action_mask for every active agent" in str(error)
    assert "['b']" in str(error)


def test_a_state_that_changes_shape_is_refused(hostile):
    error = run_until_failure(hostile("GrowingState"))
    assert isinstance(error, QMIXInputError)
    assert "fixed shape" in str(error)


def test_check_agent_on_continuous_actions_is_a_load_error_of_one_line():
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "marlspec",
            "check-agent",
            "marlspec.agents.qmix:make_async_demo",
            "--env",
            "marlspec.envs.references:BoxControl",
        ],
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert "Discrete action space" in out.stderr


# -- torch absent -------------------------------------------------------------------------


@pytest.fixture
def no_torch_env(tmp_path):
    """An environment whose Python cannot import torch (a sitecustomize blocks it)."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text("import sys\nsys.modules['torch'] = None\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(SRC), env.get("PYTHONPATH", "")])
    return env


def test_without_torch_import_marlspec_works_and_qmix_says_to_install_the_extra(no_torch_env):
    code = textwrap.dedent(
        """
        import marlspec, marlspec.agents
        try:
            import marlspec.agents.qmix
        except Exception as err:
            print(type(err).__name__, err, sep=": ")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=no_torch_env,
        timeout=60,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"{TorchUnavailable.__name__}: ")
    assert "install marlspec[torch]" in out.stdout


def test_without_torch_check_agent_on_qmix_is_a_load_error_of_one_line(no_torch_env):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "marlspec",
            "check-agent",
            "marlspec.agents.qmix:make_async_demo",
            "--env",
            "marlspec.envs.references:MaskedGrid",
        ],
        capture_output=True,
        text=True,
        env=no_torch_env,
        timeout=90,
        check=False,
    )
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    assert "install marlspec[torch]" in out.stderr
