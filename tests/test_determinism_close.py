"""A ``close()`` that fails only in the determinism runs' second process is reported.

Instance A of the determinism runs lives in a second env process, started with the next hash
seed; the check read the close() failures of the first process's host only. A red team's env
that releases its resources in the order of a set of names (one order raises, another hangs)
failed only under the second process's ``PYTHONHASHSEED`` and passed. Now a close() that raises
there is EXC-1 and one that hangs TO-1, named as instance A's, and the reproducer replays it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest

from marlspec.conformance import check_env, replay_reproducer
from marlspec.conformance.child import hash_seeds

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"
GIVEN = "5"
SECOND = hash_seeds({"PYTHONHASHSEED": GIVEN})[1]

ENV = f"""
import os, sys, threading
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv

SECOND = os.environ.get("PYTHONHASHSEED") == {SECOND!r}


class RaisesInSecondProcess(ReferenceEnv):
    def close(self):
        if SECOND:
            raise RuntimeError("sim released while the gpu context still holds it")


class HangsInSecondProcess(ReferenceEnv):
    def close(self):
        if SECOND:
            threading.Event().wait()
"""


@pytest.fixture
def closing_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    """The module's target prefix, with this process's hash seed (the children's) set."""
    monkeypatch.setenv("PYTHONHASHSEED", GIVEN)
    (tmp_path / "closing.py").write_text(ENV, encoding="utf-8")
    return f"{tmp_path / 'closing.py'}:"


def clauses(report: Any) -> set[str]:
    return {v["clause"] for v in report.to_json()["violations"]}


def test_a_close_that_raises_only_in_the_second_process_is_exc_1(closing_env):
    report = check_env(closing_env + "RaisesInSecondProcess")
    assert clauses(report) == {"EXC-1"}
    (row,) = report.to_json()["violations"]
    assert f"PYTHONHASHSEED={SECOND}" in row["message"]
    assert clauses(replay_reproducer(report.reproducers["EXC-1"])) == {"EXC-1"}


def test_a_close_that_hangs_only_in_the_second_process_is_to_1_within_its_bound(closing_env):
    started = time.monotonic()
    report = check_env(closing_env + "HangsInSecondProcess", timeout=1.0)
    assert clauses(report) == {"TO-1"}
    assert time.monotonic() - started < 30
    assert clauses(replay_reproducer(report.reproducers["TO-1"], timeout=1.0)) == {"TO-1"}
