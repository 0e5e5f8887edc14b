"""Abuse of ``marlspec check --faults``: a target that is not a ROS 2 connector, a profile that
does not exist, options that do not go together: each a usage error (exit 2, one line)."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_run import marlspec as run_cli

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = f"{ROOT / 'conformance' / 'envs' / 'reference.py'}:ReferenceEnv"


def _one_line_usage_error(out) -> str:
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, out.stderr
    return lines[0]


@pytest.mark.timeout(120)
def test_a_target_that_is_not_a_ros_connector_is_a_usage_error(tmp_path):
    junit = tmp_path / "report.xml"
    out = run_cli("check", REFERENCE, "--faults", "quick", "--junit", str(junit), no_color=True)
    line = _one_line_usage_error(out)
    assert "--faults needs a ROS 2 connector env" in line
    assert 'errors="1"' in junit.read_text(encoding="utf-8")


@pytest.mark.parametrize("profile", ["slow", "missing-schedule.toml"])
def test_a_profile_that_is_neither_named_nor_a_file_is_a_usage_error(profile):
    line = _one_line_usage_error(run_cli("check", REFERENCE, "--faults", profile, no_color=True))
    assert "not a profile" in line


def test_faults_with_replay_repro_is_a_usage_error(tmp_path):
    out = run_cli(
        "check",
        REFERENCE,
        "--faults",
        "quick",
        "--replay-repro",
        str(tmp_path / "r.json"),
        no_color=True,
    )
    assert "do not go together" in _one_line_usage_error(out)
