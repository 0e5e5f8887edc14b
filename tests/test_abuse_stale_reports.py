"""A check that cannot run (exit 2) leaves no report file that says what an earlier run found."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import pytest

from marlspec.cli import main

GOOD = "marlspec.envs.rendezvous:RendezvousEnv"


@pytest.mark.parametrize(
    "argv",
    [
        ["check", "no_such_module_xyz:Env"],
        ["check-agent", "no_such_module_xyz:make", "--env", GOOD],
        ["check-trace", "MISSING"],
    ],
    ids=["check", "check-agent", "check-trace"],
)
def test_a_load_error_replaces_an_old_passing_junit_file_and_removes_the_old_json(
    tmp_path, capsys, argv
):
    argv = [a.replace("MISSING", str(tmp_path / "missing.jsonl")) for a in argv]
    junit, report = tmp_path / "junit.xml", tmp_path / "report.json"
    junit.write_text('<testsuites tests="1" failures="0" errors="0"/>', encoding="utf-8")
    report.write_text(json.dumps({"verdict": "pass"}), encoding="utf-8")
    code = main([*argv, "--json", str(report), "--junit", str(junit)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert not report.exists()
    root = ET.parse(junit).getroot()
    assert root.attrib["errors"] == "1"
    assert root.attrib["failures"] == "0"
    (error,) = root.iter("error")
    assert error.attrib["message"] in err


def _old_passing_reports(tmp_path):
    junit, report = tmp_path / "junit.xml", tmp_path / "report.json"
    junit.write_text('<testsuites tests="1" failures="0" errors="0"/>', encoding="utf-8")
    report.write_text(json.dumps({"verdict": "pass"}), encoding="utf-8")
    return junit, report


def _error_of(junit):
    root = ET.parse(junit).getroot()
    assert (root.attrib["errors"], root.attrib["failures"]) == ("1", "0")
    (error,) = root.iter("error")
    return error


def test_an_internal_error_replaces_old_passing_reports(tmp_path, capsys, monkeypatch):
    # the red team's case: a defect of marlspec's own (exit 3) left the last run's PASS in place
    import marlspec.cli as cli

    def broken(args):
        raise RuntimeError("boom")

    monkeypatch.setattr(cli, "_check_trace", broken)
    junit, report = _old_passing_reports(tmp_path)
    trace = tmp_path / "t.jsonl"
    trace.write_text("", encoding="utf-8")
    code = main(["check-trace", str(trace), "--json", str(report), "--junit", str(junit)])
    assert code == 3
    assert "internal error: RuntimeError: boom" in capsys.readouterr().err
    assert not report.exists()
    error = _error_of(junit)
    assert error.attrib["type"] == "InternalError"
    assert "boom" in error.attrib["message"]


def test_report_paths_that_are_the_inputs_are_never_removed_before_they_are_read(tmp_path):
    trace = tmp_path / "t.jsonl"
    trace.write_text('{"event": "on_train_start"}\n', encoding="utf-8")
    code = main(["check-trace", str(trace), "--junit", str(trace)])
    assert code in (1, 2)  # whatever check-trace says of it: it read its input
    assert trace.exists()


@pytest.mark.parametrize(
    ("signum", "expected_code", "expected_type"),
    [(signal.SIGTERM, 128 + signal.SIGTERM, "Interrupted"), (signal.SIGKILL, None, "Unfinished")],
    ids=["SIGTERM", "SIGKILL"],
)
def test_a_check_stopped_by_a_signal_leaves_no_passing_report(
    tmp_path, signum, expected_code, expected_type
):
    # SIGTERM: the CLI exits 143 and says so in the JUnit file; SIGKILL: nothing of the CLI runs
    # after it, so what the file said from the start is what remains (never the old PASS)
    env_file = tmp_path / "slow_env.py"
    stepped = tmp_path / "stepped"
    env_file.write_text(
        "import pathlib, time\n"
        "from marlspec.envs.rendezvous import RendezvousEnv\n"
        "class Slow(RendezvousEnv):\n"
        "    def step(self, actions):\n"
        f"        pathlib.Path({str(stepped)!r}).touch()\n"
        "        time.sleep(0.05)\n"
        "        return super().step(actions)\n",
        encoding="utf-8",
    )
    junit, report = _old_passing_reports(tmp_path)
    argv = ["check", f"{env_file}:Slow", "--json", str(report), "--junit", str(junit)]
    process = subprocess.Popen(
        [sys.executable, "-m", "marlspec", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )
    try:
        deadline = time.monotonic() + 60
        while not stepped.exists() and time.monotonic() < deadline:  # into the check itself
            time.sleep(0.05)
        assert stepped.exists()
        process.send_signal(signum)
        code = process.wait(timeout=60)
    finally:
        process.kill()
        process.wait()
    if expected_code is not None:
        assert code == expected_code
    assert not report.exists()
    assert _error_of(junit).attrib["type"] == expected_type
