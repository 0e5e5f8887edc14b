"""The ROS benchmark runs and reports its figures; speed is measured there, not asserted here."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_ros.py"

pytestmark = pytest.mark.timeout(150)


def test_the_quick_ros_benchmark_reports_latencies_ratios_and_the_rate_sweep():
    result = subprocess.run(
        [sys.executable, str(BENCH), "--quick"],
        capture_output=True,
        text=True,
        timeout=140,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    for pattern in (
        r"raw rclpy ping-pong .* p50 +\d+\.\d+ ms +p99 +\d+\.\d+ ms",
        r"connector step .* p50 +\d+\.\d+ ms +p99 +\d+\.\d+ ms",
        r"^ratio step p50 / ping-pong p50 = \d+\.\d+x",
        r"^achieved step rate at unlimited rate: [\d,]+ steps/s",
    ):
        assert re.search(pattern, out, re.MULTILINE), (pattern, out)
    for rate in ("20", "100"):  # --quick sweeps two of the four rates
        assert re.search(rf"^ +{rate} +\d+ +\d+\.\d +\d+\.\d{{3}} ", out, re.MULTILINE), out
