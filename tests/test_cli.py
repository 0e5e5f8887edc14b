"""The CLI: demo, usage errors, and the README quickstart."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from cli_run import marlspec

ROOT = Path(__file__).resolve().parent.parent


def test_demo_prints_a_passing_verdict_and_writes_a_checkable_trace(tmp_path):
    trace = tmp_path / "demo.jsonl"
    out = marlspec("demo", "--episodes", "2", "--seed", "0", "--trace", str(trace))
    assert out.returncode == 0, out.stderr
    assert "PASS" in out.stderr
    assert "episodes: 2" in out.stderr
    assert marlspec("check-trace", str(trace)).returncode == 0


def test_demo_json_is_the_only_thing_on_stdout(tmp_path):
    out = marlspec("demo", "--episodes", "1", "--trace", str(tmp_path / "t.jsonl"), "--json", "-")
    report = json.loads(out.stdout)
    assert report["verdict"] == "pass"
    assert report["episodes"] == 1
    assert {c["name"] for c in report["checks"]} >= {"EV-2", "TC-2", "SP-1"}


def test_the_demo_is_deterministic(tmp_path):
    digests = []
    for i in range(2):
        out = marlspec(
            "demo",
            "--episodes",
            "2",
            "--seed",
            "3",
            "--trace",
            str(tmp_path / f"{i}.jsonl"),
            "--json",
            "-",
        )
        digests.append(json.loads(out.stdout)["event_digest"])
    assert digests[0] == digests[1]


def test_an_unknown_command_is_a_usage_error_in_one_line():
    out = marlspec("frobnicate")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert "Traceback" not in out.stderr


def test_a_trace_that_is_not_utf8_is_a_format_error(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_bytes(b'{"event": "on_train_start", "episode": null, "step": null}\n\xff\xfe\n')
    out = marlspec("check-trace", str(bad))
    assert out.returncode == 2
    assert "line 2" in out.stderr
    assert "Traceback" not in out.stderr


def test_the_readme_quickstart_runs_as_written(tmp_path):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    code = re.search(r"## Quickstart\n\n```python\n(.*?)```", readme, re.S).group(1)
    assert len(code.strip().splitlines()) <= 5
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["completed", "150", "pass"]


SMALL_FILES = """
import resource, runpy, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails, kills nothing
resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))
sys.argv[0] = "marlspec"
runpy.run_module("marlspec", run_name="__main__", alter_sys=True)
"""
"""``python -c SMALL_FILES ARGS`` is ``python -m marlspec ARGS`` where a file may grow to 4 KB,
past which a write fails (EFBIG) as on a full disk."""


def test_a_demo_trace_that_cannot_be_written_is_exit_2_in_one_line(tmp_path):
    # the recorder's write failed in the trainer: EXC-3, "FAIL demo", exit 1
    report = tmp_path / "r.json"
    report.write_text('{"verdict": "pass"}', encoding="utf-8")
    args = ["demo", "--episodes", "2", "--trace", "t.jsonl", "--json", "r.json"]
    out = subprocess.run(
        [sys.executable, "-c", SMALL_FILES, *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        "marlspec demo: cannot write --trace t.jsonl: File too large"
    ]
    assert not report.exists()
