"""The fault-check benchmark runs and reports its figures; speed is measured there, not here."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_faults.py"


@pytest.mark.timeout(400)
def test_the_quick_fault_benchmark_reports_wall_time_relay_ratio_and_time_to_finding():
    result = subprocess.run(
        [sys.executable, str(BENCH), "--quick"],
        capture_output=True,
        text=True,
        timeout=380,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    for pattern in (
        r"^  direct +\d+ steps  p50 +\d+\.\d+ ms  p99 +\d+\.\d+ ms",
        r"^  through relay +\d+ steps  p50 +\d+\.\d+ ms  p99 +\d+\.\d+ ms",
        r"^ratio relay p50 / direct p50 = \d+\.\d+x",
        r"^  verdict pass, wall \d+\.\d s",
        r"^  verdict fail \(ROS-1\), cell wall \d+\.\d s",
    ):
        assert re.search(pattern, out, re.MULTILINE), (pattern, out)
