"""The trace corpus in conformance/traces/ gets the verdict its manifest gives, through the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from marlspec.conformance.traces import EV_CLAUSES

CORPUS = Path(__file__).resolve().parents[1] / "conformance" / "traces"
MANIFEST: dict[str, dict[str, Any]] = tomllib.loads(
    (CORPUS / "MANIFEST.toml").read_text(encoding="utf-8")
)["trace"]

REPORT_KEYS = {"verdict", "violations", "checks", "marlspec_version", "spec_version"}


def check_trace(*args: str) -> subprocess.CompletedProcess[str]:
    """Run ``python -m marlspec check-trace ARGS`` in a fresh process."""
    return subprocess.run(
        [sys.executable, "-m", "marlspec", "check-trace", *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def cases(verdict: str) -> list[Any]:
    """One pytest param per manifest entry with this verdict; known issues are strict xfails."""
    params = []
    for name, entry in MANIFEST.items():
        if entry["verdict"] != verdict:
            continue
        marks = (
            [pytest.mark.xfail(reason=entry["known_issue"], strict=True)]
            if "known_issue" in entry
            else []
        )
        params.append(pytest.param(name, entry, id=name, marks=marks))
    return params


def assert_one_clean_line(stderr: str) -> None:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got:\n{stderr}"
    assert "Traceback" not in stderr


@pytest.mark.parametrize(("name", "entry"), cases("pass"))
def test_a_valid_trace_passes(name: str, entry: dict[str, Any]) -> None:
    result = check_trace(str(CORPUS / name), "--json", "-")
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert report["verdict"] == "pass"
    assert report["violations"] == []


@pytest.mark.parametrize(("name", "entry"), cases("fail"))
def test_an_invalid_trace_fails_with_its_clause_at_its_line(
    name: str, entry: dict[str, Any]
) -> None:
    result = check_trace(str(CORPUS / name), "--json", "-")
    assert result.returncode == 1, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert report["verdict"] == "fail"
    first = report["violations"][0]
    assert first["clause"] == entry["clause"], first
    assert first.get("line") == entry.get("line"), first


@pytest.mark.parametrize(("name", "entry"), cases("error"))
def test_a_malformed_trace_is_a_load_error_naming_its_line(
    name: str, entry: dict[str, Any]
) -> None:
    result = check_trace(str(CORPUS / name))
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stdout == ""
    assert_one_clean_line(result.stderr)
    assert f"line {entry['line']}:" in result.stderr, result.stderr


def test_the_manifest_lists_exactly_the_trace_files() -> None:
    on_disk = {p.relative_to(CORPUS).as_posix() for p in CORPUS.rglob("*.jsonl")}
    assert sorted(on_disk - MANIFEST.keys()) == [], "trace files missing from MANIFEST.toml"
    assert sorted(MANIFEST.keys() - on_disk) == [], "MANIFEST.toml names files that do not exist"


def test_every_manifest_entry_is_well_formed() -> None:
    for name, entry in MANIFEST.items():
        assert entry["verdict"] in {"pass", "fail", "error"}, name
        assert entry.get("about"), f"{name}: say what the trace shows in 'about'"
        if entry["verdict"] == "fail":
            assert entry["clause"] in EV_CLAUSES, name
        else:
            assert "clause" not in entry, name
        if entry["verdict"] == "error":
            assert isinstance(entry["line"], int), name
        if entry["verdict"] == "pass":
            assert "line" not in entry, name


def test_every_ev_clause_has_a_failing_trace() -> None:
    covered = {e["clause"] for e in MANIFEST.values() if e["verdict"] == "fail"}
    assert EV_CLAUSES, "the spec has no EV clauses"
    assert sorted(set(EV_CLAUSES) - covered) == [], "EV clauses without a failing trace"


def test_a_missing_file_is_a_load_error_on_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-trace.jsonl"
    result = check_trace(str(missing), "--json", "-")
    assert result.returncode == 2
    assert result.stdout == ""
    assert_one_clean_line(result.stderr)
    assert str(missing) in result.stderr


def test_json_to_stdout_is_only_the_report() -> None:
    for name in ("pass-one-episode.jsonl", "fail-ev2-flush-before-episode-end.jsonl"):
        result = check_trace(str(CORPUS / name), "--json", "-")
        report = json.loads(result.stdout)  # the whole of stdout is one JSON document
        assert isinstance(report, dict)
        assert report.keys() >= REPORT_KEYS
        assert {c["name"] for c in report["checks"]} == set(EV_CLAUSES)
        for violation in report["violations"]:
            assert {"clause", "message"} <= violation.keys()
