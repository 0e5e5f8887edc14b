"""The pytest plugin: its fixtures pass a conforming target and fail a broken one by clause.

Each test writes a small test file that uses the fixtures and runs pytest on it in a subprocess,
so the plugin is loaded the way a third-party project gets it: through the ``pytest11`` entry
point of the installed marlspec.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parent.parent
AGENTS = ROOT / "conformance" / "agents"
ENVS = ROOT / "conformance" / "envs"
GRID = "marlspec.envs.references:MaskedGrid"


def test_the_plugin_is_registered_through_the_pytest11_entry_point():
    from importlib.metadata import entry_points

    plugins = {ep.name: ep.value for ep in entry_points(group="pytest11")}
    assert plugins.get("marlspec") == "marlspec.pytest_plugin"


def test_check_agent_passes_a_good_agent_and_fails_a_mutant_with_its_clause(pytester):
    pytester.makepyfile(
        f"""
        def test_good(marlspec_check_agent):
            report = marlspec_check_agent("marlspec.agents:random_agent", env={GRID!r}, episodes=2)
            assert report.verdict == "pass"

        def test_learner(marlspec_check_agent):
            marlspec_check_agent({f"{AGENTS}/learner.py:q_learner"!r}, env={GRID!r}, episodes=2)

        def test_bad(marlspec_check_agent):
            marlspec_check_agent({f"{AGENTS}/mutants.py:IgnoresMask"!r}, env={GRID!r}, episodes=2)
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, failed=1)
    result.stdout.fnmatch_lines(["*_ test_bad _*", "marlspec FAIL: *IgnoresMask*", "  AG-1 *"])
    result.stdout.fnmatch_lines(["FAILED *::test_bad*"])


def test_check_agent_reports_a_hang_as_to2_without_hanging(pytester):
    hang = f"{AGENTS}/mutants.py:HangsInGetAction"
    pytester.makepyfile(
        f"""
        def test_hang(marlspec_check_agent):
            marlspec_check_agent({hang!r}, env={GRID!r}, episodes=2, timeout=1)
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["  TO-2 *get_action did not return*"])


def test_check_env_passes_a_good_env_and_fails_a_mutant_with_its_clause(pytester):
    pytester.makepyfile(
        f"""
        def test_good(marlspec_check_env):
            assert marlspec_check_env({f"{ENVS}/reference.py:ReferenceEnv"!r}).passed

        def test_bad(marlspec_check_env):
            marlspec_check_env({f"{ENVS}/mutants.py:NanReward"!r})
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*_ test_bad _*", "marlspec FAIL: *NanReward*", "  TC-5 *"])


def test_a_target_that_cannot_be_loaded_fails_the_test_with_one_line(pytester):
    pytester.makepyfile(
        f"""
        def test_factory_raises(marlspec_check_agent):
            marlspec_check_agent({f"{AGENTS}/bad_input.py:raising_factory"!r}, env={GRID!r})

        def test_no_module(marlspec_check_env):
            marlspec_check_env("no_such_package.envs:make_env")
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=2)
    result.stdout.fnmatch_lines(
        [
            "*_ test_factory_raises _*",
            "marlspec: *raising_factory: the agent factory raised FileNotFoundError: *",
            "*_ test_no_module _*",
            "marlspec: no_such_package.envs:make_env: module 'no_such_package' not found",
        ]
    )
    output = result.stdout.str()
    assert "Traceback" not in output
    assert "During handling of the above exception" not in output


def test_an_agent_module_on_the_test_path_is_importable_in_the_checking_child(pytester):
    """A module importable by the test (here via pytest's ``pythonpath`` option) must also be
    importable by the child interpreter that runs the check."""
    pytester.makeini("[pytest]\npythonpath = lib\n")
    lib = pytester.mkdir("lib")
    (lib / "my_agents.py").write_text(
        "from marlspec.agents import random_agent as make_agent\n", encoding="utf-8"
    )
    pytester.makepyfile(
        f"""
        def test_mine(marlspec_check_agent):
            marlspec_check_agent("my_agents:make_agent", env={GRID!r}, episodes=2)
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1)


def test_check_agent_given_a_class_fails_the_test_in_one_line(pytester):
    # a red team passed the agent class itself: a raw TypeError from deep in subprocess
    pytester.makepyfile(
        f"""
        class Agent:
            def get_action(self, request):
                return {{}}

        def test_class(marlspec_check_agent):
            marlspec_check_agent(Agent, env={GRID!r})
        """
    )
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(failed=1)
    result.stdout.fnmatch_lines(["*marlspec: check_agent takes target strings*not agent=*"])
    result.stdout.no_fnmatch_line("*TypeError*")
