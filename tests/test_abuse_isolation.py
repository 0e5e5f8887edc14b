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
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
from cli_run import marlspec

GRID = "marlspec.envs.references:MaskedGrid"

ENV_HEADER = "import os, sys\nfrom marlspec.envs.references import MaskedGrid\n\n"
AGENT_HEADER = "import os, sys\n\n"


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
    def __init__(self, spec=None):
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
        ("reset", "raise KeyboardInterrupt"),
        ("step", "os._exit(0)"),
    ],
)
def test_an_env_that_exits_or_interrupts_fails_exc_1(tmp_path, method, statement):
    env = env_raising(tmp_path, method, statement)
    out = marlspec("check", env, "--json", "-", cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    assert "EXC-1" in clauses(out)


@pytest.mark.parametrize("hook", ["on_exception", "on_train_end"])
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


# -- a target is imported only in the child, bounded, and a failure is exit 2 ------------------

HOSTILE_IMPORTS = {
    "exit_0": ("import sys\nsys.exit(0)\n", "called sys.exit(0)"),
    "exit_5": ("import sys\nsys.exit(5)\n", "called sys.exit(5)"),
    "segfault": ("import ctypes\nctypes.string_at(0)\n", "killed the child (signal 11"),
    "hang": ("import time\ntime.sleep(1000)\n", "did not finish within 1 s"),
    "interrupt": ("raise KeyboardInterrupt\n", "raised KeyboardInterrupt"),
    "os_exit": ("import os\nos._exit(0)\n", "killed the child (exit code 0)"),
}
"""Module bodies that never finish importing normally, and what the load error says."""


def hostile_module(tmp_path: Path, case: str) -> str:
    body, _ = HOSTILE_IMPORTS[case]
    # a fake verdict first: nothing the target prints may reach the report stream
    write(tmp_path, f"{case}.py", 'print(\'{"verdict": "pass"}\')\n' + body)
    return f"{case}.py:Env"


def assert_load_error(out: subprocess.CompletedProcess[str], target: str, reason: str) -> None:
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert out.stdout == ""
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert target in lines[0]
    assert reason in lines[0]


@pytest.mark.parametrize("case", sorted(HOSTILE_IMPORTS))
def test_check_loads_the_env_target_only_in_the_child(tmp_path, case):
    target = hostile_module(tmp_path, case)
    junit = tmp_path / "junit.xml"
    out = marlspec(
        "check", target, "--timeout", "1", "--json", "-", "--junit", str(junit), cwd=tmp_path
    )
    assert_load_error(out, target, HOSTILE_IMPORTS[case][1])
    root = ET.parse(junit).getroot()  # no verdict for a load error, and never a green one
    assert (root.attrib["errors"], root.attrib["failures"]) == ("1", "0")


def slow_build(tmp_path: Path, seconds: float) -> str:
    """An env target whose first instance takes ``seconds`` to build (a sim starting)."""
    body = f"""
import time

BUILT = []


class Env(MaskedGrid):
    def __init__(self):
        if not BUILT:
            time.sleep({seconds})
        BUILT.append(1)
        super().__init__()
"""
    return write(tmp_path, "slow_build.py", ENV_HEADER + body) + ":Env"


def test_building_the_env_is_bounded_by_its_own_bound_not_by_the_per_call_one(tmp_path):
    # --timeout bounds each env call; building an instance gets at least 30 s, so a target that
    # takes a while to build (a ROS sim and its graph) is checked, not called hung
    target = slow_build(tmp_path, 2.5)
    out = marlspec("check", target, "--timeout", "1", "--json", "-", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["verdict"] == "pass"


def test_a_build_past_the_build_bound_is_a_load_error_naming_the_bound(tmp_path):
    target = slow_build(tmp_path, 1000)
    out = marlspec(
        "check", target, "--timeout", "1", "--build-timeout", "2", "--json", "-", cwd=tmp_path
    )
    assert_load_error(out, target, "building the env failed")
    assert "env.make() did not return within 2 s" in out.stderr


@pytest.mark.parametrize("case", ["exit_0", "segfault", "hang"])
def test_check_agent_loads_the_agent_target_only_in_the_child(tmp_path, case):
    target = hostile_module(tmp_path, case)
    out = marlspec(
        "check-agent", target, "--env", GRID, "--timeout", "1", "--json", "-", cwd=tmp_path
    )
    assert_load_error(out, target, HOSTILE_IMPORTS[case][1])


@pytest.mark.parametrize("case", ["exit_0", "segfault", "hang"])
def test_check_agent_loads_the_env_target_only_in_the_child(tmp_path, case):
    target = hostile_module(tmp_path, case)
    out = marlspec(
        "check-agent",
        "marlspec.agents:random_agent",
        "--env",
        target,
        "--timeout",
        "1",
        "--json",
        "-",
        cwd=tmp_path,
    )
    assert_load_error(out, target, HOSTILE_IMPORTS[case][1])


def test_what_a_good_target_prints_never_reaches_the_json_on_stdout(tmp_path):
    write(
        tmp_path,
        "chatty.py",
        """
        import os
        print('{"verdict": "pass"}')
        os.write(1, b'{"verdict": "pass"}\\n')
        from marlspec.envs.references import MaskedGrid as Env
        from marlspec.agents import random_agent
        """,
    )
    env = marlspec("check", "chatty.py:Env", "--json", "-", cwd=tmp_path)
    assert env.returncode == 0, env.stderr
    json.loads(env.stdout)  # one object: nothing else on stdout
    agent = marlspec(
        "check-agent",
        "chatty.py:random_agent",
        "--env",
        "chatty.py:Env",
        "--json",
        "-",
        "--episodes",
        "2",
        cwd=tmp_path,
    )
    json.loads(agent.stdout)
    assert '"verdict": "pass"}\n{' not in agent.stdout


# -- replay --agent: the same rule for what an agent target names, loaded in the child ----------


@pytest.fixture(scope="module")
def odometry_bag(tmp_path_factory):
    pytest.importorskip("rosbags")
    from replay_bags import write_odometry

    bag = tmp_path_factory.mktemp("bags") / "odometry"
    write_odometry(bag, seconds=1.0)
    return bag


def replay(bag: Path, agent: str, cwd: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    from replay_bags import ODOMETRY_MAPPING

    return marlspec(
        "replay",
        str(bag),
        "--mapping",
        str(ODOMETRY_MAPPING),
        "--agent",
        agent,
        "--json",
        "-",
        *extra,
        cwd=cwd,
    )


AGENTS = """
import numpy as np

def act(request):
    return {a: np.array([0.2, 0.3]) for a in request.agents}

class Forward:
    def get_action(self, request):
        return act(request)

def make():
    return Forward()

forward = Forward()
"""


@pytest.mark.parametrize("attr", ["Forward", "make", "forward"])
def test_replay_agent_takes_a_class_a_factory_or_an_instance(tmp_path, odometry_bag, attr):
    write(tmp_path, "agents.py", AGENTS)
    out = replay(odometry_bag, f"agents.py:{attr}", tmp_path)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["verdict"] == "pass"
    assert report["mode"] == "evaluation"


@pytest.mark.parametrize("case", ["exit_0", "segfault", "hang"])
def test_replay_loads_the_agent_only_in_the_child(tmp_path, odometry_bag, case):
    target = hostile_module(tmp_path, case)
    out = replay(odometry_bag, target, tmp_path, "--timeout", "1")
    assert_load_error(out, target, HOSTILE_IMPORTS[case][1])


@pytest.mark.parametrize("statement", ["raise SystemExit(0)", "os._exit(0)"])
def test_replay_with_an_agent_that_exits_fails_exc_2(tmp_path, odometry_bag, statement):
    agent = agent_raising(tmp_path, statement)  # replay has no EnvSpec: spec=None is given
    out = replay(odometry_bag, agent, tmp_path)
    assert out.returncode == 1, out.stderr
    assert "EXC-2" in clauses(out)


# -- a mapping's reward function is user code too: imported only in the child -------------------


def reward_mapping(tmp_path: Path, target: str) -> Path:
    from replay_bags import ODOMETRY_MAPPING

    text = ODOMETRY_MAPPING.read_text(encoding="utf-8")
    old = 'reward = { function = "observation_delta_norm", components = [0, 1] }'
    assert old in text
    mapping = tmp_path / "rewarded.toml"
    mapping.write_text(text.replace(old, f'reward = {{ function = "{target}" }}'), "utf-8")
    return mapping


def replay_logged(bag: Path, mapping: Path, cwd: Path, *extra: str) -> Any:
    return marlspec("replay", str(bag), "--mapping", str(mapping), "--json", "-", *extra, cwd=cwd)


@pytest.mark.parametrize("case", ["exit_0", "segfault", "hang"])
def test_replay_loads_a_reward_function_only_in_the_child(tmp_path, odometry_bag, case):
    target = hostile_module(tmp_path, case).replace(":Env", ":reward")
    mapping = reward_mapping(tmp_path, str(tmp_path / target))
    out = replay_logged(odometry_bag, mapping, tmp_path, "--timeout", "1")
    assert_load_error(out, target.rpartition(":")[0], HOSTILE_IMPORTS[case][1])


def test_a_reward_function_that_kills_the_process_fails_exc_1(tmp_path, odometry_bag):
    write(
        tmp_path,
        "rewards.py",
        "import os\n\ndef reward(agent, obs, action, nxt):\n    os._exit(0)\n",
    )
    mapping = reward_mapping(tmp_path, str(tmp_path / "rewards.py") + ":reward")
    out = replay_logged(odometry_bag, mapping, tmp_path)
    assert out.returncode == 1, out.stderr
    assert clauses(out) == {"EXC-1"}


def test_a_reward_function_is_called_in_the_child_and_the_replay_passes(tmp_path, odometry_bag):
    body = (
        "import sys\n\ndef reward(agent, obs, action, nxt):\n"
        "    return float(sys.modules['__main__'].__spec__.name == 'marlspec.replay.child')\n"
    )
    write(tmp_path, "rewards.py", body)
    mapping = reward_mapping(tmp_path, str(tmp_path / "rewards.py") + ":reward")
    out = replay_logged(odometry_bag, mapping, tmp_path, "--dump", str(tmp_path / "steps.jsonl"))
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["mode"] == "logged"
    lines = (tmp_path / "steps.jsonl").read_text(encoding="utf-8").splitlines()
    rewards = [r for line in lines for r in json.loads(line)["rewards"].values()]
    assert rewards
    assert set(rewards) == {1.0}  # every call ran in the replay's child
