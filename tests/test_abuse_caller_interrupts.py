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

import textwrap
from pathlib import Path

import pytest
from cli_run import python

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

IN_A_GC_CALLBACK = """
import gc
import signal
import sys

from marlspec.conformance import check_agent, check_env


class Alarm(BaseException):
    pass


fired = []


def on_alarm(signum, frame):  # lands the interrupt in a collection at once
    fired.append(True)
    gc.collect()


def during_collection(phase, info):  # where pytest-timeout's exception once landed
    if fired and phase == "start":
        fired.clear()
        raise Alarm("timeout")


signal.signal(signal.SIGALRM, on_alarm)
gc.callbacks.append(during_collection)
signal.setitimer(signal.ITIMER_REAL, 0.8)
try:
    if sys.argv[1] == "env":
        report = check_env("slow_env.py:SlowOK")
    else:
        report = check_agent("marlspec.agents:random_agent", env="slow_env.py:SlowOK", episodes=2)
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
    out = python(str(caller), str(after_s), cwd=folder)
    expected = raised.partition("(")[0]
    assert out.stdout.strip().splitlines()[-1:] == [f"RAISED {expected}"], out.stdout + out.stderr


def test_a_gate_whose_timeout_fired_fails(folder: Path):
    (folder / "test_gate.py").write_text(textwrap.dedent(GATE), encoding="utf-8")
    out = python("-m", "pytest", "-q", "-p", "no:cacheprovider", "test_gate.py", cwd=folder)
    # red either way: 1 (the test failed), or 3 when the timeout's exception lands in pytest's
    # own reporting code (its INTERNALERROR, seen once in the fresh-clone CI), never 0
    assert out.returncode in (1, 3), out.stdout[-3000:]
    assert "1 passed" not in out.stdout
    assert "EXC-1" not in out.stdout  # the env is not blamed for the caller's timeout
    if out.returncode == 1:
        assert "1 failed" in out.stdout
        assert "Timeout" in out.stdout


def test_an_interrupt_python_could_not_raise_is_raised_when_the_block_ends():
    from marlspec.conformance.interrupts import kept_interrupts

    class Dies:
        def __init__(self, error: BaseException) -> None:
            self.error = error

        def __del__(self) -> None:
            raise self.error  # in __del__: "unraisable", Python prints it and goes on

    with pytest.raises(SystemExit), kept_interrupts():
        Dies(SystemExit(3))
    with kept_interrupts():  # an Exception there is a bug of its own, not an interrupt
        Dies(ValueError("not an interrupt"))


@pytest.mark.parametrize("kind", ["env", "agent"])
def test_an_interrupt_in_a_garbage_collection_callback_stops_the_check(folder: Path, kind: str):
    caller = folder / "gc_caller.py"
    caller.write_text(textwrap.dedent(IN_A_GC_CALLBACK), encoding="utf-8")
    out = python(str(caller), kind, cwd=folder)
    assert out.stdout.strip().splitlines()[-1:] == ["RAISED Alarm"], out.stdout + out.stderr


def test_the_fault_search_raises_the_callers_interrupt_not_a_flaky_failure():
    # Hypothesis's find() replayed the SystemExit, found it flaky and raised FlakyFailure
    from marlspec.conformance.fault_search import SearchBudget, shrink_schedule

    calls = []

    def fails(schedule) -> bool:
        calls.append(schedule)
        if len(calls) == 2:
            raise SystemExit(143)  # what a SIGTERM handler raises, in the second run
        return False

    with pytest.raises(SystemExit):
        shrink_schedule(fails, 0, SearchBudget())
    assert len(calls) == 2  # not run again
