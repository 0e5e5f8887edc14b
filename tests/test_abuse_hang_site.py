"""A hang is reported with where it hung: the innermost frames of the stuck call.

Before, TO-1 said only "env.step() did not return within 2 s"; a user with a large env (or a
connector blocked in middleware) had no place to start. ``marlspec check`` now asks the hung
child for its stacks (``faulthandler`` on SIGUSR1, registered before user code) just before it
kills it; the trainer's own bound reads the stuck worker thread's frames.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

from cli_run import marlspec as run_cli

import marlspec
from marlspec.conformance.child import hang_site
from marlspec.errors import StepTimeout

WORKER = "marlspec-env-call"


def wait_until(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        threading.Event().wait(0.02)
    return True


ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

ENV = f"""
import signal, sys, time
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv

def wait_for_the_robot():
    while True:
        time.sleep(0.05)

class HangsDeepInStep(ReferenceEnv):
    def step(self, actions):
        wait_for_the_robot()

class HangsAndTakesTheSignal(ReferenceEnv):
    def reset(self, seed=None, options=None):
        signal.signal(signal.SIGUSR1, signal.SIG_IGN)  # the stacks are never printed
        return super().reset(seed, options)

    def step(self, actions):
        wait_for_the_robot()
"""


def check(tmp_path: Path, name: str) -> subprocess.CompletedProcess[str]:
    path = tmp_path / "hang_env.py"
    path.write_text(ENV, encoding="utf-8")
    return run_cli("check", f"{path}:{name}", "--timeout", "1", "--json", "-", no_color=True)


def test_a_hang_in_check_names_the_function_and_file_it_hung_in(tmp_path: Path) -> None:
    done = check(tmp_path, "HangsDeepInStep")
    assert done.returncode == 1, done.stderr
    report = json.loads(done.stdout)
    hangs = [v for v in report["violations"] if v["clause"] == "TO-1"]
    assert hangs, report["violations"]
    message = hangs[0]["message"]
    assert "wait_for_the_robot (" in message, message
    assert "hang_env.py:" in message
    assert "<- step (" in message  # the caller, next
    assert "File " not in message  # a summary, never the whole dump


def test_a_child_that_takes_the_signal_over_still_fails_within_the_bound(tmp_path: Path) -> None:
    started = time.monotonic()
    done = check(tmp_path, "HangsAndTakesTheSignal")
    assert done.returncode == 1, done.stderr
    report = json.loads(done.stdout)
    # the API-7 probe's step hangs first, before any reset took the signal over: its dump came
    hangs = [v for v in report["violations"] if v["clause"] == "TO-1"]
    probe = [v for v in hangs if "for API-7" in v["message"]]
    assert len(probe) == 1, hangs
    assert "it was in wait_for_the_robot" in probe[0]["message"]
    after = [v for v in hangs if v not in probe]  # the search's, after reset took it over
    assert after, report["violations"]
    assert "it was in" not in after[0]["message"]  # no dump came: nothing made up
    assert time.monotonic() - started < 60


def test_the_trainers_own_bound_names_where_the_worker_is_stuck() -> None:
    sys.path.insert(0, str(ENVS))
    try:
        from reference import ReferenceEnv
    finally:
        sys.path.remove(str(ENVS))

    released = threading.Event()  # so the abandoned worker thread ends with the test
    before = threading.enumerate()  # workers other tests in this process left are not ours

    def wait_for_the_robot() -> None:
        while not released.is_set():
            time.sleep(0.02)

    class HangsInStep(ReferenceEnv):  # type: ignore[misc,valid-type]
        def step(self, actions):  # type: ignore[no-untyped-def]
            wait_for_the_robot()

    with marlspec.Trainer(HangsInStep(), marlspec.RandomAgent(seed=0), step_timeout=0.5) as trainer:
        summary = trainer.run(episodes=1, seed=0, raise_on_failure=False)
    errors = [info.error for info in summary.exceptions]
    assert errors, summary
    assert isinstance(errors[0], StepTimeout)
    assert errors[0].where.startswith("wait_for_the_robot (tests/test_abuse_hang_site.py:")
    assert "it was in wait_for_the_robot" in str(errors[0])
    released.set()
    assert wait_until(
        lambda: not [t for t in threading.enumerate() if t.name == WORKER and t not in before], 5.0
    )


def test_hang_site_reads_the_main_thread_of_a_faulthandler_dump() -> None:
    dump = (
        "Thread 0x00007f1 (most recent call first):\n"
        '  File "/usr/lib/python3.11/threading.py", line 320 in wait\n'
        '  File "/x/site-packages/rclpy/executors.py", line 700 in spin_once\n'
        "\n"
        "Current thread 0x00007f0 (most recent call first):\n"
        '  File "/home/u/robot/bridge.py", line 331 in publish\n'
        '  File "/home/u/robot/env.py", line 313 in step\n'
        '  File "/home/u/robot/env.py", line 90 in run\n'
        '  File "/home/u/robot/main.py", line 5 in <module>\n'
    )
    assert hang_site(dump) == (
        "publish (robot/bridge.py:331) <- step (robot/env.py:313) <- run (robot/env.py:90)"
    )
    assert hang_site("no dump here\n") == ""
