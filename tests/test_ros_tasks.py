"""Pluggable tasks: a user's task (a real file in tmp_path) drives the connector's observations,
rewards and terminations end to end with the built-in sim; its outputs are checked with the
spec's clauses; a task that raises is named, and ``marlspec check`` shows no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from marlspec.errors import ContractViolation
from marlspec.ros import (
    CommitMilestone,
    Ros2ParallelEnv,
    SimConfig,
    SimProcess,
    TaskError,
    TaskStep,
    load_config,
)
from marlspec.ros.task import Sample
from marlspec.ros.tasks import CheckedTask, load_task
from marlspec.ros.testing import running_sim

pytestmark = pytest.mark.timeout(240)

AGENTS = ("robot_0", "robot_1")

TASK = textwrap.dedent(
    """
    import numpy as np
    from gymnasium import spaces
    from marlspec.ros import TaskResult

    class ReachX:
        \"\"\"Observations: x, y, the commit mod 7; reward: the linear command; done at 2.\"\"\"

        def __init__(self, agents):
            self.agents = agents
            self.obs = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)
            self.act = spaces.Discrete(2)

        def observation_space(self, agent):
            return self.obs

        def action_space(self, agent):
            return self.act

        def command(self, agent, action):
            if action not in (0, 1):
                raise ValueError(f"action {action!r} is not 0 or 1")
            return (0.1 * action, 0.0)

        def observe(self, sample):
            return np.array([sample.x, sample.y, sample.commit % 7], dtype=np.float32)

        def reset(self, seed, samples):
            return {a: self.observe(samples[a]) for a in self.agents}

        def step(self, step):
            done = step.step_index >= 2
            return TaskResult(
                {a: self.observe(step.samples[a]) for a in step.active},
                {a: step.commands[a][0] for a in step.active},
                dict.fromkeys(step.active, done),
                dict.fromkeys(step.active, False),
            )

    class WrongShape(ReachX):
        def step(self, step):
            result = super().step(step)
            return result._replace(observations={a: np.zeros(4, np.float32) for a in step.active})

    class WrongDtype(ReachX):
        def reset(self, seed, samples):
            return {a: np.zeros(3, np.float64) for a in self.agents}

    class Forgets(ReachX):
        def step(self, step):
            result = super().step(step)
            return result._replace(rewards={step.active[0]: 1.0})

    class Strange(ReachX):
        def step(self, step):
            result = super().step(step)
            return result._replace(terminations={**result.terminations, "ghost": False})

    class NotBool(ReachX):
        def step(self, step):
            result = super().step(step)
            return result._replace(truncations=dict.fromkeys(step.active, 0))

    class Raises(ReachX):
        def step(self, step):
            if step.step_index >= 1:
                raise RuntimeError("boom in the user's task")
            return super().step(step)
    """
)


@pytest.fixture
def task_file(tmp_path: Path) -> Path:
    path = tmp_path / "mytasks.py"
    path.write_text(TASK)
    return path


def sample(commit: int) -> Sample:
    return Sample(commit, 0.5, -0.5, 0.0, 0.0, 0.0)


def a_step(active: tuple[str, ...] = AGENTS, index: int = 0) -> TaskStep:
    return TaskStep(
        active,
        {a: sample(3) for a in AGENTS},
        dict.fromkeys(active, (0.1, 0.0)),
        CommitMilestone(3, dict.fromkeys(active, 3)),
        index,
    )


def checked(task_file: Path, name: str) -> CheckedTask:
    target = f"{task_file}:{name}"
    return CheckedTask(load_task(target, AGENTS), AGENTS, target)


def test_a_user_task_is_checked_and_passes_through(task_file):
    task = checked(task_file, "ReachX")
    observations = task.reset(0, {a: sample(0) for a in AGENTS})
    assert observations["robot_0"].tolist() == [0.5, -0.5, 0.0]
    result = task.step(a_step(index=2))
    assert result.rewards == {"robot_0": 0.1, "robot_1": 0.1}
    assert result.terminations == dict.fromkeys(AGENTS, True)
    assert task.command("robot_0", 1) == (0.1, 0.0)
    with pytest.raises(ValueError, match="not 0 or 1"):  # an invalid action stays a ValueError
        task.command("robot_0", 5)


@pytest.mark.parametrize(
    ("name", "clause", "words"),
    [
        ("WrongShape", "SP-1", "shape (4,)"),
        ("Forgets", "API-1", "no entry for robot_1"),
        ("Strange", "API-6", "ghost"),
        ("NotBool", "API-5", "not a bool"),
    ],
)
def test_a_task_output_that_breaks_its_declaration_names_the_clause_and_the_task(
    task_file, name, clause, words
):
    task = checked(task_file, name)
    task.reset(0, {a: sample(0) for a in AGENTS})
    with pytest.raises(ContractViolation) as caught:
        task.step(a_step())
    assert caught.value.clause == clause
    message = caught.value.findings[0].message
    assert words in message
    assert f"{task_file}:{name}" in message


def test_a_reset_observation_of_the_wrong_dtype_is_sp_1(task_file):
    task = checked(task_file, "WrongDtype")
    with pytest.raises(ContractViolation) as caught:
        task.reset(0, {a: sample(0) for a in AGENTS})
    assert caught.value.clause == "SP-1"
    assert "float64" in caught.value.findings[0].message


def test_a_task_that_raises_or_cannot_load_is_a_task_error_naming_it(task_file):
    task = checked(task_file, "Raises")
    task.step(a_step(index=0))
    with pytest.raises(TaskError, match=r"Raises raised in step\(\).*boom"):
        task.step(a_step(index=1))
    with pytest.raises(TaskError, match="NoSuchTask"):
        load_task(f"{task_file}:NoSuchTask", AGENTS)
    with pytest.raises(TaskError, match="looks like"):
        load_task("no_colon", AGENTS)
    with pytest.raises(TaskError, match="lacks observation_space"):
        CheckedTask(object(), AGENTS)


def test_task_in_toml_is_the_task_target(tmp_path, task_file):
    path = tmp_path / "c.toml"
    path.write_text(f'task = "{task_file}:ReachX"\n')
    assert load_config(path).task_target == f"{task_file}:ReachX"


# -- end to end with the sim -----------------------------------------------------------------


def test_a_user_task_drives_the_env_end_to_end(domain, task_file):
    sim = SimConfig(robots=2, rate=20)
    config = sim.connector(domain_id=domain, task_target=f"{task_file}:ReachX")
    with running_sim(sim, domain), Ros2ParallelEnv(config) as env:
        assert env.observation_space("robot_0").shape == (3,)
        assert env.action_space("robot_0").n == 2
        observations, _ = env.reset(seed=0)
        assert all(o.shape == (3,) for o in observations.values())
        rewards_seen = []
        for _ in range(3):
            observations, rewards, terminations, _, _ = env.step(dict.fromkeys(env.agents, 1))
            rewards_seen.append(rewards)
            milestone = env.marlspec_extras()[0]
            for agent, observation in observations.items():
                assert observation[2] == milestone.observed[agent] % 7
        assert rewards_seen[0] == pytest.approx(dict.fromkeys(AGENTS, 0.1))
        assert terminations == dict.fromkeys(AGENTS, True)
        assert env.agents == []


def test_a_task_object_given_to_the_env_is_used(domain, task_file):
    sim = SimConfig(robots=2, rate=20)
    task = load_task(f"{task_file}:WrongShape", AGENTS)
    with (
        running_sim(sim, domain),
        Ros2ParallelEnv(sim.connector(domain_id=domain), task=task) as env,
    ):
        env.reset(seed=0)
        with pytest.raises(ContractViolation) as caught:
            env.step(dict.fromkeys(env.agents, 1))
    assert caught.value.clause == "SP-1"


def test_a_task_that_cannot_load_fails_the_build_and_stops_the_owned_sim(domain, task_file):
    sim = SimConfig(robots=2, rate=20)
    process = SimProcess(sim, domain_id=domain).start()
    try:
        config = sim.connector(domain_id=domain, task_target=f"{task_file}:Nope")
        with pytest.raises(TaskError, match="Nope"):
            Ros2ParallelEnv(config, sim=process)
        assert process.poll() is not None  # the env owned it and closed it
    finally:
        process.close()


def test_marlspec_check_of_an_env_whose_task_raises_names_the_task_without_a_traceback(
    tmp_path, task_file
):
    target = tmp_path / "target.py"
    target.write_text(
        "from marlspec.ros import SimConfig, embedded_env\n"
        "def make():\n"
        f"    return embedded_env(SimConfig(robots=2, rate=20), task_target={str(task_file)!r}"
        " + ':Raises')\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{target}:make", "--json", "-"],
        capture_output=True,
        text=True,
        timeout=200,
        check=False,
    )
    assert out.returncode == 1, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["verdict"] == "fail"
    messages = [v["message"] for v in report["violations"] if v["clause"] == "EXC-1"]
    assert messages, report["violations"]
    assert any("Raises raised in step()" in m and "boom" in m for m in messages)
    assert "Traceback" not in out.stderr
    assert "Traceback" not in out.stdout
