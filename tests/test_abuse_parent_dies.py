"""A checked child outlives no checker: when the process that runs the check dies without
cleaning up (SIGKILL, or a caller of the Python API killed by a signal it has no handler for),
the env or agent child kills itself and what it started, instead of running the user's code on
in a session of its own with nobody to report to."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)

TARGETS = """
import os
import threading

import numpy as np

from marlspec.envs.references import BoxControl

PIDS = {pids!r}


def hang():
    threading.Event().wait()


class HangingAgent:
    deterministic = True

    def __init__(self, spec):
        with open(PIDS, "a") as log:
            log.write(f"{{os.getpid()}}\\n")

    def get_action(self, request):
        hang()


class HangingEnv(BoxControl):
    def step(self, actions):
        with open(PIDS, "a") as log:
            log.write(f"{{os.getpid()}}\\n")
        hang()
"""

CALLER = """
import sys

from marlspec.conformance import check_agent, check_env

kind, target = sys.argv[1], sys.argv[2]
if kind == "agent":
    check_agent(target, env="marlspec.envs.references:BoxControl", timeout=300, episodes=1)
else:
    check_env(target, timeout=300)
"""


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as stat:  # a zombie waits only for its reaper
        return stat.read().rsplit(")", 1)[1].split()[0] != "Z"


def wait_for(condition, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


@pytest.mark.parametrize(("kind", "name"), [("agent", "HangingAgent"), ("env", "HangingEnv")])
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_the_child_dies_with_the_api_caller(tmp_path: Path, kind: str, name: str, how: int):
    pids = tmp_path / "pids.log"
    targets = tmp_path / "targets.py"
    targets.write_text(textwrap.dedent(TARGETS.format(pids=str(pids))), encoding="utf-8")
    caller = tmp_path / "caller.py"
    caller.write_text(textwrap.dedent(CALLER), encoding="utf-8")
    process = subprocess.Popen(
        [sys.executable, str(caller), kind, f"{targets}:{name}"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    child = None
    try:
        assert wait_for(lambda: pids.exists() and pids.read_text().strip(), 60), (
            process.poll(),
            process.stderr.read().decode()[-2000:] if process.poll() is not None else "",
        )
        child = int(pids.read_text().split()[0])
        assert child != process.pid
        assert alive(child)
        os.kill(process.pid, how)  # the API has no handler: nothing cleans up in the caller
        process.wait(timeout=30)
        assert wait_for(lambda: not alive(child), 15), f"the {kind} child {child} lives on"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        if child is not None and alive(child):  # a failed test leaves no orphan behind
            os.killpg(child, signal.SIGKILL)  # the child leads a session (and group) of its own
