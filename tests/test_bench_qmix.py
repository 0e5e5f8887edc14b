"""The QMIX benchmark runs and reports both placements; speed is measured there, not here."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_qmix.py"


def test_the_quick_qmix_benchmark_reports_latency_and_updates_per_second() -> None:
    pytest.importorskip("torch")
    result = subprocess.run(
        [sys.executable, str(BENCH), "--quick"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    for mode in ("async", "process", "sequential"):
        assert re.search(rf"^{mode}: act latency p50 \d+\.\d+ ms, p99 \d+\.\d+ ms", out, re.M), out
        assert re.search(rf"^{mode}: \d+ updates in \d+\.\d+ s = \d+\.\d+ per s", out, re.M), out
