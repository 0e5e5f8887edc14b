"""A checking process with more than 1023 files open (a long test session's) is checked alike.

``select.select`` raises ``ValueError`` for a descriptor past 1023, and every pipe or socket
the check opens lands past it in such a process: the thread that gathers the child's output
died, so a hang's TO-1 no longer said where the env hung, and starting the sim waited on its
ready line with ``select`` too (a raw ``ValueError``). The waits are ``poll`` now. Each case
runs in a child interpreter that opens 1,100 files first (its soft limit raised to fit).
"""

from __future__ import annotations

import resource
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HANGS_IN_STEP = f"{ROOT}/conformance/envs/mutants.py:HangsInStep"

MANY_FILES = """
import os, resource
soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, min(4096, hard)), hard))
held = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
assert held[-1] > 1023
"""

pytestmark = pytest.mark.skipif(
    resource.getrlimit(resource.RLIMIT_NOFILE)[1] < 2048, reason="the hard limit of files is low"
)


def _run(script: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", MANY_FILES + textwrap.dedent(script)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_a_hang_still_says_where_it_hung_with_many_files_open() -> None:
    printed = _run(
        f"""
        from marlspec.conformance import Profile, check_env

        tiny = Profile(examples=1, episodes=1, max_steps=5, drawn_steps=2, det_episodes=1)
        report = check_env({HANGS_IN_STEP!r}, profile=tiny, seed=0, timeout=1)
        for finding in report.violations:
            print(finding.clause, finding.message)
        """
    )
    assert printed.startswith("TO-1 ")
    assert "it was in" in printed
    assert "mutants.py" in printed


def test_the_sim_starts_with_many_files_open() -> None:
    pytest.importorskip("rclpy")
    printed = _run(
        """
        from marlspec.ros import SimConfig
        from marlspec.ros.testing import isolated_domain, running_sim

        with isolated_domain() as domain, running_sim(SimConfig(robots=1, rate=0), domain) as sim:
            print("ready", sim.pid is not None)
        """
    )
    assert printed.strip() == "ready True"
