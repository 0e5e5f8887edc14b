"""The task of docs/ros2.md ("Your own task", examples/ros/reach_x_task.py) meets the task
checks the connector applies (no ROS graph needed: the checks are the env's ``CheckedTask``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from marlspec.errors import ContractViolation
from marlspec.ros.commit import CommitMilestone
from marlspec.ros.task import Sample
from marlspec.ros.tasks import CheckedTask, TaskStep, load_task

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "ros" / "reach_x_task.py"
AGENTS = ("robot_0", "robot_1")


def checked() -> CheckedTask:
    return CheckedTask(load_task(f"{EXAMPLE}:ReachX", AGENTS), AGENTS, "ReachX")


def samples(x: float) -> dict[str, Sample]:
    return {a: Sample(1, x, 0.0, 0.0, 0.0, 0.0, (0.5,)) for a in AGENTS}


def test_the_documented_task_passes_the_connector_checks() -> None:
    task = checked()
    first = task.reset(0, samples(1.0))
    assert set(first) == set(AGENTS)
    assert first["robot_0"].tolist() == pytest.approx([1.0, 0.0, 0.5])
    assert task.command("robot_0", 1) == (0.1, 0.0)
    result = task.step(
        TaskStep(AGENTS, samples(-2.0), {a: (0.1, 0.0) for a in AGENTS}, CommitMilestone(1), 99)
    )
    assert result.rewards == {"robot_0": -2.0, "robot_1": -2.0}
    assert all(result.terminations.values())


def test_a_broken_variant_of_it_is_refused_with_sp_1() -> None:
    task = checked()
    out_of_space = samples(50.0)  # the Box is [-10, 10]
    with pytest.raises(ContractViolation) as caught:
        task.reset(0, out_of_space)
    assert {f.clause for f in caught.value.findings} == {"SP-1"}
