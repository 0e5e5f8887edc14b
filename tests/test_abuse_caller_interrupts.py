"""The caller's interrupt stops a check; it never turns into a PASS or into the env's finding.

A red team's CI gate went green after its pytest-timeout had fired: the timeout's exception
(pytest's ``Failed``, a ``BaseException``) or a SIGTERM handler's ``SystemExit`` landed in the
checker's process while it waited for the env's child; the trainer took it for the step's
failure, Hypothesis took it for a failing example, replayed it, found it flaky and searched on,
and the check passed (or blamed the correct env with an EXC-1 for the late reply it then read as
the answer to ``close()``). No user code runs in the checker's process, so such an exception is
the caller's: it now propagates, and the child is killed.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

SLOW_ENV = f"""
import sys
import time

sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv


class SlowOK(ReferenceEnv):
    # a correct env whose step takes 20 ms: a check of it lasts a few seconds
    def step(self, actions):
        time.sleep(0.02)
        return super().step(actions)
"""

CALLER = """
import signal
import sys

from marlspec.conformance import check_env


class Alarm(BaseException):
    pass


def interrupt(signum, frame):
    raise {raised}


signal.signal(signal.SIGALRM, interrupt)
signal.setitimer(signal.ITIMER_REAL, float(sys.argv[1]))
try:
    report = check_env("slow_env.py:SlowOK")
except BaseException as err:
    print("RAISED", type(err).__name__)
else:
    print("RETURNED", report.verdict)
"""

GATE = """
import pytest


@pytest.mark.timeout(1.5)
def test_the_gate(marlspec_check_env):
    marlspec_check_env("slow_env.py:SlowOK")
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "slow_env.py").write_text(textwrap.dedent(SLOW_ENV), encoding="utf-8")
    return tmp_path


@pytest.mark.parametrize("raised", ["SystemExit(143)", "Alarm('timeout')"])
@pytest.mark.parametrize("after_s", [0.8, 1.6, 2.4])
def test_check_env_raises_the_callers_interrupt(folder: Path, raised: str, after_s: float):
    caller = folder / "caller.py"
    caller.write_text(textwrap.dedent(CALLER.format(raised=raised)), encoding="utf-8")
    out = subprocess.run(
        [sys.executable, str(caller), str(after_s)],
        cwd=folder,
        capture_output=True,
        check=False,
        text=True,
        timeout=120,
    )
    expected = raised.partition("(")[0]
    assert out.stdout.strip().splitlines()[-1:] == [f"RAISED {expected}"], out.stdout + out.stderr


def test_a_gate_whose_timeout_fired_fails(folder: Path):
    (folder / "test_gate.py").write_text(textwrap.dedent(GATE), encoding="utf-8")
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_gate.py"],
        cwd=folder,
        capture_output=True,
        check=False,
        text=True,
        timeout=120,
    )
    assert out.returncode == 1, out.stdout[-3000:]
    assert "1 failed" in out.stdout
    assert "Timeout" in out.stdout
    assert "EXC-1" not in out.stdout  # the env is not blamed for the caller's timeout
