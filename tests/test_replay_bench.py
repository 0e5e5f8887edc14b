"""The replay benchmark runs and reports every ratio line; speed is measured there, not here."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_replay.py"


def test_the_quick_replay_benchmark_reports_each_variant_against_the_raw_read(
    capsys, monkeypatch
) -> None:
    spec = importlib.util.spec_from_file_location("bench_replay", BENCH)
    assert spec is not None
    assert spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "bench_replay", bench)  # its dataclasses look it up
    spec.loader.exec_module(bench)
    assert bench.main(["--quick", "--storage", "mcap"]) == 0
    out = capsys.readouterr().out
    for bag, variants in (
        ("real mcap", ("env", "trainer_obs", "trainer", "replay_bag", "cli")),
        ("small mcap", ("env", "trainer_obs", "trainer", "replay_bag")),
    ):
        for variant in variants:
            line = rf"^\[{bag}\] {variant}: [\d,]+ transitions/s = \d+\.\d+x raw\+decode"
            assert re.search(line, out, re.MULTILINE), out
    assert re.search(r"^recording: .* us/step with BagRecorder", out, re.MULTILINE), out


def test_the_benchmark_runs_one_variant_untimed_for_callgrind(capsys, monkeypatch) -> None:
    spec = importlib.util.spec_from_file_location("bench_replay", BENCH)
    assert spec is not None
    assert spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "bench_replay", bench)
    spec.loader.exec_module(bench)
    args = ["--only", "replay_bag", "--bag", "real", "--storage", "mcap", "--messages", "60"]
    assert bench.main([*args, "--runs", "2"]) == 0
    assert "x raw+decode" not in capsys.readouterr().out
