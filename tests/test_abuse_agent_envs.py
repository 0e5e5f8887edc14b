"""The env a user names for ``marlspec check-agent``: an env factory that cannot build an env is
the env's failure, never the agent's.

A factory that raises, returns no env or returns a marlspec adapter it built itself (which would
be used as built, its own checks off) is bad input: exit 2, one line naming the env target, no
report. Before, a raising factory was the agent's EXC-2 ("the check of the agent failed", exit 1)
and an adapter was used as given (PASS). A factory that fails only when the determinism run
builds its env leaves AG-7 not judged, saying why, and blames nobody.
"""

from __future__ import annotations

import textwrap

import pytest
from cli_run import marlspec

from marlspec.conformance import check_agent
from marlspec.conformance.report import CheckStatus

ENVS = """
from marlspec.checks.findings import FindingLog, Mode
from marlspec.envs import adapt
from marlspec.envs.rendezvous import RendezvousEnv

BUILT = []


def an_adapter():
    return adapt(RendezvousEnv(), FindingLog(Mode.COLLECT), checks=False)


def raises():
    raise ValueError("no simulator licence")


def not_an_env():
    return 3


def no_agents():
    env = RendezvousEnv()
    env.possible_agents = []
    return env


def fails_from_the_second_build():
    BUILT.append(1)
    if len(BUILT) >= 2:
        raise RuntimeError("the licence server went away")
    return RendezvousEnv()


def fails_from_the_third_build():
    BUILT.append(1)
    if len(BUILT) >= 3:
        raise RuntimeError("the licence server went away")
    return RendezvousEnv()
"""


@pytest.fixture(scope="module")
def envs(tmp_path_factory):
    path = tmp_path_factory.mktemp("agent_envs") / "envs.py"
    path.write_text(textwrap.dedent(ENVS))
    return path


@pytest.mark.parametrize(
    ("name", "says"),
    [
        ("an_adapter", "the env factory returned a marlspec adapter (ParallelAdapter), not an env"),
        ("raises", "the env factory raised ValueError: no simulator licence"),
        ("not_an_env", "int is not a PettingZoo ParallelEnv or AECEnv nor a gymnasium.Env"),
        ("no_agents", "API-1: the env has no possible_agents"),
        ("fails_from_the_second_build", "the env factory raised RuntimeError: the licence"),
    ],
)
def test_an_env_factory_that_builds_no_env_is_exit_2_naming_the_env(envs, tmp_path, name, says):
    target = f"{envs}:{name}"
    report = tmp_path / "r.json"
    run = marlspec(
        "check-agent", "marlspec.agents:random_agent", "--env", target, "--json", str(report)
    )
    assert run.returncode == 2, (run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith(f"marlspec check-agent: {target}: "), lines[0]
    assert says in lines[0]
    assert "Traceback" not in run.stderr
    assert "EXC-2" not in run.stderr
    assert run.stdout == ""
    assert not report.exists()


def test_a_factory_failing_in_the_determinism_run_leaves_ag7_not_judged_blaming_nobody(envs):
    target = f"{envs}:fails_from_the_third_build"
    report = check_agent("marlspec.agents:random_agent", env=target, seed=0)
    assert report.verdict != "fail", [f.message for f in report.violations]
    assert not report.violations
    row = next(c for c in report.checks if c.name == "AG-7")
    assert row.status is not CheckStatus.PASS
    assert "not judged: the determinism run stopped" in row.detail
    assert "the env factory raised RuntimeError: the licence server went away" in row.detail
