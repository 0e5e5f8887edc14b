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
    assert out.returncode == 0, out.stderr[-2000:]
    report = json.loads(out.stdout)
    assert report["verdict"] == "pass"
    assert report["violations"] == []
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert statuses["TC-2"] == statuses["DET-1"] == statuses["TO-1"] == "pass"
    assert report["coverage"]["second_episode"]
