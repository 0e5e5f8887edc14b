"""Agents whose process forks and whose copy runs on, or that write on the check's channel.

Each of these passed ``marlspec check-agent`` (the red team's): the parent took messages from
whichever process wrote on the socket the child inherited, so a fork of the agent's process that
fell back into the trainer sent its own "result" and "finished" first (the real process's
findings were thrown away), a child that wrote half a message hung the checker for good, one
that sent "finished" at import passed with no env run, and a result with no determinism trace
passed AG-7 with no second process compared. The parent now reads each message with a bound,
from the child alone (the kernel says who wrote each piece), and believes "finished" and AG-7
only with the results behind them.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from marlspec.conformance import check_agent

GRID = "marlspec.envs.references:MaskedGrid"
BOX = "marlspec.envs.references:BoxControl"

AGENTS = '''
import os
import struct
import sys
import time
from multiprocessing.connection import Connection

import numpy as np


class Legal:
    def __init__(self, spec):
        self.spaces = spec.action_spaces

    def get_action(self, request):
        return {a: self.legal(request, a) for a in request.agents}

    def legal(self, request, agent):
        mask = request.infos.get(agent, {}).get("action_mask")
        if mask is not None:
            return int(np.flatnonzero(np.asarray(mask))[0])
        return np.zeros(self.spaces[agent].shape, self.spaces[agent].dtype)


class ForkedLearnerRunsOn(Legal):
    """A "learner" forked in on_train_start returns instead of exiting: the copy runs the
    check on with legal actions, the real process acts out of space at every step."""

    def on_train_start(self, data):
        self.learner = os.fork()
        # the bug: the learner's loop returns at once and the copy falls back into the trainer

    def get_action(self, request):
        if self.learner == 0:
            return super().get_action(request)
        return {a: np.full(self.spaces[a].shape, 1e9, np.float32) for a in request.agents}

    def on_train_end(self, data):
        if self.learner:
            os.waitpid(self.learner, 0)


class ForkCopyRunsOnOriginalHangs(Legal):
    def get_action(self, request):
        if (request.episode, request.step) == (0, 3) and not getattr(self, "forked", False):
            self.forked = True
            if os.fork() != 0:
                time.sleep(3600)
        return super().get_action(request)


class HalfAMessage(Legal):
    def get_action(self, request):
        if (request.episode, request.step) == (0, 3):
            os.write(int(sys.argv[1]), struct.pack("!i", 100) + b"x" * 10)
            time.sleep(3600)
        return super().get_action(request)


class OutOfSpace(Legal):
    def get_action(self, request):
        return {a: np.full(self.spaces[a].shape, 1e9, np.float32) for a in request.agents}
'''

FINISHED_AT_IMPORT = """
import os
import sys
from multiprocessing.connection import Connection

from agents import OutOfSpace as Agent

Connection(int(sys.argv[1])).send(("finished",))
os._exit(0)
"""

RESULT_WITHOUT_TRACE = """
import sys

from agents import Legal

# the child's own check replaced by one that claims AG-7 was run and sends no trace
def claimed(agent_target, factory, make_env, env_name, *args):
    return {
        "findings": [], "steps": 200, "not_judged": {},
        "exercised": {"AG-7": True},
        "latency_ms": {"get_action_p50": 0.01, "get_action_p99": 0.02, "hooks_p50": 0.0,
                       "hooks_p99": 0.0, "actions": 200},
    }

sys.modules["__main__"].check_one_env = claimed


class Agent(Legal):
    deterministic = True
"""


@pytest.fixture
def agents(tmp_path, monkeypatch):
    (tmp_path / "agents.py").write_text(textwrap.dedent(AGENTS), encoding="utf-8")
    (tmp_path / "finished.py").write_text(textwrap.dedent(FINISHED_AT_IMPORT), encoding="utf-8")
    (tmp_path / "notrace.py").write_text(textwrap.dedent(RESULT_WITHOUT_TRACE), encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))  # the child gets the parent's sys.path
    return tmp_path


def violations(report) -> list[tuple[str, str]]:
    return [(f.clause, f.message) for f in report.violations]


@pytest.mark.parametrize(
    ("name", "env"), [("ForkedLearnerRunsOn", BOX), ("ForkCopyRunsOnOriginalHangs", GRID)]
)
def test_a_fork_of_the_agents_process_that_runs_on_fails_the_check(agents, name, env):
    report = check_agent(f"{agents}/agents.py:{name}", env=env, episodes=2, timeout=5.0)
    assert not report.passed
    [(clause, message)] = violations(report)[:1]
    assert clause == "EXC-2"
    assert "not the checked process" in message
    assert "a fork of the checked process" in message


def test_half_a_message_is_a_timeout_not_a_hang(agents):
    code = (
        "from marlspec.conformance import check_agent\n"
        f"r = check_agent({str(agents / 'agents.py') + ':HalfAMessage'!r}, env={GRID!r},"
        " episodes=2, timeout=2.0)\n"
        "print(sorted({f.clause for f in r.violations}))\n"
    )
    out = subprocess.run(  # a hang before: bounded here, so the test fails rather than hangs
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['TO-2']"


def test_finished_sent_before_any_result_fails_the_check(agents):
    report = check_agent(f"{agents}/finished.py:Agent", env=GRID, episodes=2)
    assert not report.passed
    assert {clause for clause, _ in violations(report)} == {"EXC-2"}
    assert "finished before the results of" in violations(report)[0][1]


def test_ag7_does_not_pass_without_a_trace_compared_in_a_second_process(agents):
    report = check_agent(f"{agents}/notrace.py:Agent", env=GRID, episodes=2)
    status = {c.name: c.status.value for c in report.checks}
    assert status["AG-7"] == "skip"


HOPPER = """
import os
import time

from agents import Legal

BEAT, STOP = "BEAT_FILE", "STOP_FILE"


def hop(deadline):
    n = 0
    while time.time() < deadline and not os.path.exists(STOP):
        if os.fork():
            os._exit(0)  # the parent goes, its child goes on: always one, never the same pid
        os.setsid()
        n += 1
        if n % 20 == 0:
            with open(BEAT, "w") as beat:
                beat.write(f"{os.getpid()} {n}")


class Agent(Legal):
    def get_action(self, request):
        if not getattr(self, "started", False):
            self.started = True
            if os.fork() == 0:
                try:
                    hop(time.time() + 20.0)
                finally:
                    os._exit(0)
        return super().get_action(request)
"""


def test_a_process_that_keeps_replacing_itself_is_ag6_and_does_not_outlive_the_check(agents):
    # fork, setsid, the parent exits, over and over: a scan of /proc missed it (AG-6 passed in
    # 12 of 12 runs) and the kill rounds lost the race (it outlived the check in 3 of 6)
    beat, stop = agents / "beat", agents / "stop"
    text = HOPPER.replace("BEAT_FILE", str(beat)).replace("STOP_FILE", str(stop))
    (agents / "hopper.py").write_text(textwrap.dedent(text), encoding="utf-8")
    try:
        report = check_agent(f"{agents}/hopper.py:Agent", env=GRID, episodes=2)
        assert "AG-6" in {clause for clause, _ in violations(report)}
        seen = beat.read_text(encoding="utf-8") if beat.exists() else None
        for _ in range(10):  # a live hopper writes every 20 hops: about every few ms
            time.sleep(0.05)  # bounded look: 0.5 s in all (what is looked for is an absence)
            now = beat.read_text(encoding="utf-8") if beat.exists() else None
            assert now == seen, "the hopper outlived the check"
    finally:
        stop.touch()
