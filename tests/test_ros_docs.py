"""Every ``py`` block of docs/ros2.md runs and prints what the page says it prints."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from marlspec.ros.testing import isolated_domain

PAGE = Path(__file__).resolve().parents[1] / "docs" / "ros2.md"
BLOCK = re.compile(r"^```py\n(.*?)^```$", re.MULTILINE | re.DOTALL)

EXPECTED = {
    1: ["status: completed, steps: 120, findings: 0", "action_age: mean 1."],
    2: [
        "reset commit 1 [-1, -1]",
        "target 4 {'robot_0': 4, 'robot_1': 4} {'robot_0': 1, 'robot_1': 1}",
    ],
}

pytestmark = pytest.mark.timeout(120)


def blocks() -> list[str]:
    return [m.group(1) for m in BLOCK.finditer(PAGE.read_text(encoding="utf-8"))]


def test_every_block_has_an_expectation():
    assert len(blocks()) == len(EXPECTED)


@pytest.mark.parametrize("number", sorted(EXPECTED))
def test_the_block_runs_and_prints_what_the_page_says(number, tmp_path):
    code = blocks()[number - 1]
    with isolated_domain():
        result = subprocess.run(
            [sys.executable, "-c", code],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=110,
            check=False,
        )
    assert result.returncode == 0, result.stderr
    missing = [line for line in EXPECTED[number] if line not in result.stdout]
    assert missing == [], result.stdout
    page = PAGE.read_text(encoding="utf-8")
    for line in EXPECTED[number]:
        assert " ".join(line.split()) in " ".join(page.split())
