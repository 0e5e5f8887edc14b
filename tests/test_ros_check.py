"""The fixed target: ``marlspec check marlspec.ros:demo_env`` certifies the ROS 2 connector."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.timeout(900)
def test_marlspec_check_certifies_the_embedded_ros2_demo_env():
    out = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", "marlspec.ros:demo_env", "--json", "-"],
        capture_output=True,
        text=True,
        check=False,
        timeout=800,
    )
    report = json.loads(out.stdout) if out.stdout.strip() else {}
    found = [  # what failed, whole: the report's repr was cut before its violations
        {k: v for k, v in f.items() if k != "reproducer"} for f in report.get("violations", [])
    ]
    assert out.returncode == 0, (found, out.stderr[-2000:])
    assert report["verdict"] == "pass"
    assert report["violations"] == []
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses["TC-2"] == statuses["DET-1"] == statuses["TO-1"] == "pass"
    assert report["coverage"]["second_episode"]


@pytest.mark.timeout(120)
def test_check_of_a_ros_target_that_does_not_match_its_graph_reports_the_graph_error(tmp_path):
    # with the default bounds, as a user runs it: building gets at least 30 s (BUILD_TIMEOUT),
    # above the connector's own (its 6 s connect timeout, then stopping the sim), so the check
    # ends with the ROS-4 error, not with "did not return within" (on two busy cores the sim's
    # start and stop took the build past the 10 s of one env call)
    target = tmp_path / "wrong_topic.py"
    target.write_text(
        "from marlspec.ros import SimConfig, embedded_env\n\n\n"
        "def make():\n"
        "    sim = SimConfig(robots=1, rate=20)\n"
        '    return embedded_env(sim, observation_topic="/{robot}/nope")\n',
        encoding="utf-8",
    )
    out = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{target}:make"],
        capture_output=True,
        text=True,
        check=False,
        timeout=100,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert "ROS-4" in out.stderr
    assert "nothing publishes /robot_0/nope" in out.stderr
    assert "did not return within" not in out.stderr
