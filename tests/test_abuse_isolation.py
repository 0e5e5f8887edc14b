"""Hostile targets cannot fool the gate: user code runs only in the supervised child.

Each case is a small real env, agent or module written to ``tmp_path`` and checked through the
real CLI (``python -m marlspec ...``) in a subprocess: an interrupt or exit raised by user code
is that component's failure (EXC-1 for the env, EXC-2 for the agent), and a target that cannot
be loaded (it exits, crashes or hangs while imported) is exit 2 with one line, never a pass, and
nothing it prints reaches the report stream.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

GRID = "marlspec.envs.references:MaskedGrid"

ENV_HEADER = "import os, sys\nfrom marlspec.envs.references import MaskedGrid\n\n"
AGENT_HEADER = "import os, sys\n\n"


def marlspec(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "marlspec", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        check=False,
        timeout=120,
    )


def write(tmp_path: Path, name: str, text: str) -> str:
    (tmp_path / name).write_text(textwrap.dedent(text))
    return name


def clauses(out: subprocess.CompletedProcess[str]) -> set[str]:
    report = json.loads(out.stdout)
    assert report["verdict"] == ("pass" if out.returncode == 0 else "fail")
    return {v["clause"] for v in report["violations"]}


def agent_raising(tmp_path: Path, statement: str) -> str:
    name = write(
        tmp_path,
        "hostile_agent.py",
        AGENT_HEADER
        + f"""
class Agent:
    def __init__(self, spec):
        self.spec = spec

    def get_action(self, request):
        {statement}
""",
    )
    return f"{name}:Agent"


def env_raising(tmp_path: Path, method: str, statement: str) -> str:
    signature = "self, actions" if method == "step" else "self, seed=None, options=None"
    name = write(
        tmp_path,
        "hostile_env.py",
        ENV_HEADER
        + f"""
class Env(MaskedGrid):
    def {method}({signature}):
        {statement}
""",
    )
    return f"{name}:Env"


# -- an interrupt or exit raised by user code is the component's failure -----------------------


@pytest.mark.parametrize(
    "statement",
    ["raise SystemExit(0)", "raise KeyboardInterrupt", "raise GeneratorExit", "os._exit(0)"],
)
def test_an_agent_that_exits_or_interrupts_in_get_action_fails_exc_2(tmp_path, statement):
    agent = agent_raising(tmp_path, statement)
    out = marlspec(
        "check-agent", agent, "--env", GRID, "--episodes", "2", "--json", "-", cwd=tmp_path
    )
    assert out.returncode == 1, out.stderr
    assert "EXC-2" in clauses(out)


@pytest.mark.parametrize(
    ("method", "statement"),
    [
        ("step", "raise SystemExit(0)"),
        ("step", "raise KeyboardInterrupt"),
        ("reset", "raise SystemExit(0)"),
        ("reset", "raise KeyboardInterrupt"),
        ("step", "os._exit(0)"),
    ],
)
def test_an_env_that_exits_or_interrupts_fails_exc_1(tmp_path, method, statement):
    env = env_raising(tmp_path, method, statement)
    out = marlspec("check", env, "--json", "-", cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    assert "EXC-1" in clauses(out)


@pytest.mark.parametrize("hook", ["on_episode_end", "on_exception", "on_train_end"])
def test_an_agent_hook_that_exits_fails_exc_2(tmp_path, hook):
    name = write(
        tmp_path,
        "hostile_hook.py",
        f"""
        from marlspec.agents import RandomAgent

        class Agent(RandomAgent):
            def __init__(self, spec):
                super().__init__(seed=0)

            def {hook}(self, data):
                raise SystemExit(0)
        """,
    )
    out = marlspec(
        "check-agent",
        f"{name}:Agent",
        "--env",
        GRID,
        "--episodes",
        "2",
        "--json",
        "-",
        cwd=tmp_path,
    )
    assert out.returncode == 1, out.stderr
    assert "EXC-2" in clauses(out)
