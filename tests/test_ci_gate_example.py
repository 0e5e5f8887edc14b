"""examples/ci_gate behaves as its README and docs/ci.md say: the documented commands are run.

The commands run in a copy of the example project (so nothing is written into the source tree,
and neither this repository's pyproject.toml nor its conftest.py is in play). ``pip install -e
.`` is stood in for by ``PYTHONPATH=src`` for the ``marlspec`` commands; ``pytest`` gets the
project's import path from the example's own ``pyproject.toml``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "ci_gate"
README = EXAMPLE / "README.md"
WORKFLOW = EXAMPLE / ".github" / "workflows" / "marlspec-gate.yml"
CI_DOC = ROOT / "docs" / "ci.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```$", re.MULTILINE | re.DOTALL)

GATE = "pytest --junitxml=reports/pytest.xml"
EXIT_CODES = {
    "mkdir -p reports": 0,
    GATE: 1,  # the planted bad agent's test fails; the other two pass
    "marlspec check gate_demo.envs:make_env --junit reports/check-env.xml": 0,
    "marlspec check-agent gate_demo.agents:make_good_agent --env gate_demo.envs:make_env "
    "--junit reports/check-agent.xml": 0,
    "marlspec check-agent gate_demo.agents:make_bad_agent --env gate_demo.envs:make_env": 1,
}
"""Every command of the README that runs something, with the exit code the README states."""
INSTALL = ("pip install marlspec", "pip install -e .")


def blocks(path: Path, language: str) -> list[str]:
    return [m.group(2) for m in BLOCK.finditer(path.read_text("utf-8")) if m.group(1) == language]


def lines_of(path: Path, language: str) -> list[str]:
    return [line.split("  #")[0].strip() for b in blocks(path, language) for line in b.splitlines()]


def workflow_commands() -> list[str]:
    """The shell lines of the workflow's ``run:`` steps."""
    commands, in_block = [], False
    for line in WORKFLOW.read_text("utf-8").splitlines():
        stripped = line.strip()
        if stripped.startswith("run: |"):
            in_block = True
        elif stripped.startswith("run: "):
            commands.append(stripped.removeprefix("run: "))
            in_block = False
        elif in_block and line.startswith(" " * 10):
            commands.append(stripped)
        else:
            in_block = False
    return commands


@dataclass(frozen=True)
class Ran:
    code: int
    output: str


def run(command: str, cwd: Path) -> Ran:
    argv = shlex.split(command)
    env = dict(os.environ)
    if argv[0] == "pytest":
        argv = [sys.executable, "-m", "pytest", *argv[1:]]
    elif argv[0] == "marlspec":
        argv = [sys.executable, "-m", "marlspec", *argv[1:]]
        env["PYTHONPATH"] = os.pathsep.join(filter(None, ["src", env.get("PYTHONPATH")]))
    result = subprocess.run(
        argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=240, check=False
    )
    return Ran(result.returncode, result.stdout + result.stderr)


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    copy = tmp_path_factory.mktemp("gate") / "ci_gate"
    shutil.copytree(
        EXAMPLE, copy, ignore=shutil.ignore_patterns("__pycache__", "reports", ".hypothesis")
    )
    return copy


@pytest.fixture(scope="module")
def ran(project) -> dict[str, Ran]:
    """Every README command, run as documented (``mkdir`` first, then the rest concurrently)."""
    first = run("mkdir -p reports", project)
    rest = [command for command in EXIT_CODES if command != "mkdir -p reports"]
    with ThreadPoolExecutor(len(rest)) as pool:
        outcomes = dict(zip(rest, pool.map(lambda c: run(c, project), rest), strict=True))
    return {"mkdir -p reports": first, **outcomes}


# -- what the documents say ---------------------------------------------------------------------


def test_the_readme_commands_are_the_ones_this_test_runs():
    documented = [line for line in lines_of(README, "bash") if line]
    assert [line for line in documented if line not in INSTALL] == list(EXIT_CODES)
    assert all(line in documented for line in INSTALL)


def test_the_commands_in_docs_ci_are_the_example_readme_commands():
    readme = set(lines_of(README, "bash"))
    shown = [line for line in lines_of(CI_DOC, "bash") if line]
    assert shown
    assert [line for line in shown if line not in readme] == []


def test_the_workflow_in_docs_ci_is_the_example_workflow_and_runs_the_readme_commands():
    assert blocks(CI_DOC, "yaml") == [WORKFLOW.read_text("utf-8")]
    readme = set(lines_of(README, "bash"))
    assert [c for c in workflow_commands() if c not in readme] == []
    assert GATE in workflow_commands()
    assert "actions/upload-artifact@v4" in WORKFLOW.read_text("utf-8")


def test_the_python_block_of_docs_ci_is_the_example_gate_test():
    gate = (EXAMPLE / "tests" / "test_gate.py").read_text("utf-8")
    shown = blocks(CI_DOC, "python")
    assert shown
    assert all(block in gate for block in shown)


def test_our_own_test_run_does_not_collect_the_example():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))
    assert config["tool"]["pytest"]["ini_options"]["testpaths"] == ["tests"]
    assert not EXAMPLE.is_relative_to(ROOT / "tests")


# -- what the commands do -----------------------------------------------------------------------


@pytest.mark.parametrize("command", list(EXIT_CODES))
def test_each_command_exits_as_documented(command, ran):
    assert ran[command].code == EXIT_CODES[command], ran[command].output


def test_the_gate_fails_exactly_the_planted_bad_agent_naming_its_clause(ran, project):
    suite = ET.parse(project / "reports" / "pytest.xml").getroot().find("testsuite")
    assert suite is not None
    outcomes = {
        case.get("name"): "failed" if case.find("failure") is not None else "passed"
        for case in suite.findall("testcase")
    }
    assert outcomes == {
        "test_the_env_conforms": "passed",
        "test_the_agent_conforms": "passed",
        "test_the_planted_bad_agent_conforms": "failed",
    }
    failure = next(c for c in suite.findall("testcase") if c.find("failure") is not None)
    assert "  AG-1 [" in failure.find("failure").text
    assert "Traceback" not in ran[GATE].output


def test_the_failure_shown_in_docs_ci_is_what_the_gate_prints(ran):
    shown = [b for b in blocks(CI_DOC, "text") if b.startswith("marlspec FAIL:")]
    assert len(shown) == 1
    missing = [line for line in shown[0].splitlines() if line not in ran[GATE].output]
    assert missing == []


@pytest.mark.parametrize("name", ["check-env.xml", "check-agent.xml"])
def test_the_cli_junit_reports_parse_and_pass(name, ran, project):
    root = ET.parse(project / "reports" / name).getroot()
    assert root.tag == "testsuites"
    assert root.get("failures") == "0"
    assert int(root.get("tests")) > 0


def test_the_bad_agent_cli_names_its_clause(ran):
    output = ran[
        "marlspec check-agent gate_demo.agents:make_bad_agent --env gate_demo.envs:make_env"
    ].output
    assert "AG-1" in output
    assert "Traceback" not in output
