"""An env whose ``close()`` hangs, raises or dies is not certified: its user's program would hang or
crash at its end.

``marlspec check`` bounds ``close()`` like ``reset`` and ``step`` (clause TO-1); before, the
bounded call's timeout was swallowed and such an env passed (slowly: one timeout per run).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

ENV = f"""
import os, sys, time
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv

class HangsInClose(ReferenceEnv):
    def close(self):
        with open(os.environ.get("CLOSE_LOG", os.devnull), "a") as log:
            log.write("close\\n")
        time.sleep(3600)

class RaisesInClose(ReferenceEnv):
    def close(self):
        raise RuntimeError("close failed on purpose")

class ExitsInClose(ReferenceEnv):
    def close(self):
        os._exit(0)

class SegfaultsInClose(ReferenceEnv):
    def close(self):
        import ctypes
        ctypes.string_at(0)

class ClosesSlowly(ReferenceEnv):
    def close(self):
        time.sleep(0.2)
"""


def check(tmp_path: Path, name: str, *args: str) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "close_env.py"
    path.write_text(ENV, encoding="utf-8")
    return subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{path}:{name}", "--timeout", "2", *args],
        capture_output=True,
        text=True,
        env={**os.environ, "NO_COLOR": "1", "CLOSE_LOG": str(tmp_path / "closes.log")},
        timeout=120,
        check=False,
    )


def test_an_env_that_hangs_in_close_fails_to_1_and_replays(tmp_path: Path) -> None:
    repro, junit = tmp_path / "repro.json", tmp_path / "junit.xml"
    done = check(
        tmp_path, "HangsInClose", "--json", "-", "--junit", str(junit), "--save-repro", str(repro)
    )
    assert done.returncode == 1, done.stderr
    report = json.loads(done.stdout)
    assert report["verdict"] == "fail"
    clauses = {v["clause"] for v in report["violations"]}
    assert clauses == {"TO-1"}
    (violation,) = report["violations"]
    assert "close()" in violation["message"]
    assert 'type="TO-1"' in junit.read_text(encoding="utf-8")
    # one hanging close() waited for, not one per instance (each costs a whole timeout)
    assert (tmp_path / "closes.log").read_text(encoding="utf-8").count("close") == 1
    again = check(tmp_path, "HangsInClose", "--replay-repro", str(repro), "--json", "-")
    assert again.returncode == 1, again.stderr
    assert {v["clause"] for v in json.loads(again.stdout)["violations"]} == {"TO-1"}


def test_a_close_within_the_bound_is_no_finding(tmp_path: Path) -> None:
    done = check(tmp_path, "ClosesSlowly", "--json", "-")
    assert done.returncode == 0, done.stdout + done.stderr
    assert json.loads(done.stdout)["verdict"] == "pass"


def test_an_env_that_raises_in_close_fails_exc_1(tmp_path: Path) -> None:
    done = check(tmp_path, "RaisesInClose", "--json", "-")
    assert done.returncode == 1, done.stderr
    (violation,) = json.loads(done.stdout)["violations"]
    assert violation["clause"] == "EXC-1"
    assert "close failed on purpose" in violation["message"]
    assert "env.close" in violation["message"]


@pytest.mark.parametrize(
    ("name", "how"),
    [("ExitsInClose", "exit code 0"), ("SegfaultsInClose", "SIGSEGV")],
)
def test_an_env_that_dies_in_close_fails_exc_1(tmp_path: Path, name: str, how: str) -> None:
    # a red team's case: the crash was taken for the child being gone already, and passed
    done = check(tmp_path, name, "--json", "-")
    assert done.returncode == 1, done.stderr
    (violation,) = json.loads(done.stdout)["violations"]
    assert violation["clause"] == "EXC-1"
    assert "close()" in violation["message"]
    assert how in violation["message"]
