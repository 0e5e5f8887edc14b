"""The trainer benchmark runs and reports both ratios; speed is measured there, not here."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_trainer.py"


def test_the_quick_benchmark_reports_both_ratios() -> None:
    result = subprocess.run(
        [sys.executable, str(BENCH), "--quick"],
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    out = result.stdout
    assert re.search(r"^ratio trainer\(validators off\)/bare = \d+\.\d+x", out, re.MULTILINE), out
    assert re.search(r"^ratio trainer\(all validators\)/bare = \d+\.\d+x", out, re.MULTILINE), out
    assert re.search(r"^bare loop: \d+\.\d+ ", out, re.MULTILINE), out
    assert re.search(r"^env\.step alone: \d+\.\d+ ", out, re.MULTILINE), out


def test_one_counted_run_reports_its_steps() -> None:
    result = subprocess.run(
        [sys.executable, str(BENCH), "--count", "strict", "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "strict: " in result.stdout
    assert "steps counted" in result.stdout
