"""The Python API behind ``marlspec check``: ``check_env``, reproducers, replay, coverage."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from corpus import ReferenceEnv, mutants

from marlspec.conformance import (
    ENV_CLAUSES,
    PROFILES,
    Profile,
    Reproducer,
    check_env,
    load_reproducers,
    replay_reproducer,
    replay_reproducers,
    save_reproducers,
)
from marlspec.errors import LoadError

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parent.parent
NAN_REWARD = "conformance/envs/mutants.py:NanReward"
SMALL = Profile(examples=2, episodes=2, max_steps=30, drawn_steps=4, det_episodes=2)
"""A profile small enough for an env whose episodes never end."""


def make_reference() -> ReferenceEnv:
    """A module-level factory: picklable by reference, importable in the checking child."""
    return ReferenceEnv()


class Endless(ReferenceEnv):
    """Correct, but no agent ever terminates or is truncated."""

    leave_at = max_cycles = 10**9

    def observe(self, agent):
        index = self.possible_agents.index(agent)
        return np.array([self.t % 10, index, self.rng.uniform(-1, 1)], dtype=np.float32)


def statuses(report) -> dict[str, str]:
    return {c.name: c.status.value for c in report.checks}


# -- factories -------------------------------------------------------------------------------


def test_a_module_level_factory_is_checked_in_a_child_and_named_by_its_module():
    report = check_env(make_reference)
    assert report.verdict == "pass", report.findings
    assert report.target == "test_check_api:make_reference"
    assert report.meta["processes"] >= 1


def test_an_env_class_is_a_factory_too():
    report = check_env(mutants.NanReward)
    assert report.verdict == "fail"
    assert {f.clause for f in report.violations} == {"TC-5"}


def test_an_unpicklable_factory_is_a_clear_load_error_before_any_process_starts():
    started = time.monotonic()
    with pytest.raises(LoadError, match="cannot be sent to a child process") as caught:
        check_env(lambda: ReferenceEnv())  # noqa: PLW0108 - a lambda cannot be pickled
    assert "module-level function or class" in str(caught.value)
    assert "\n" not in str(caught.value)
    assert time.monotonic() - started < 5


def test_a_bad_target_string_is_a_load_error_not_an_exit():
    with pytest.raises(LoadError, match="has no attribute 'Missing'"):
        check_env("conformance/envs/reference.py:Missing")


# -- reproducers -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nan_report():
    return check_env(NAN_REWARD, seed=0)


def test_a_failure_has_a_shrunk_reproducer_for_its_clause(nan_report):
    assert set(nan_report.reproducers) == {"TC-5"}
    repro = nan_report.reproducers["TC-5"]
    assert repro.clause == "TC-5"
    assert repro.target == NAN_REWARD
    assert repro.max_steps == PROFILES["quick"].max_steps
    assert repro.steps == 1  # NanReward breaks TC-5 at step 0: nothing shorter shows it
    (joint,) = repro.episodes[0]
    assert set(joint) == {"agent_0", "agent_1", "agent_2"}
    assert all(action == 0 for action in joint.values())  # shrunk to the simplest action


def test_a_reproducer_replays_its_clause(nan_report):
    replayed = replay_reproducer(nan_report.reproducers["TC-5"])
    assert replayed.verdict == "fail"
    assert {f.clause for f in replayed.violations} == {"TC-5"}
    assert replayed.meta["runs"] == 1


def test_reproducers_round_trip_through_their_file(nan_report, tmp_path):
    path = tmp_path / "repro.json"
    save_reproducers(path, list(nan_report.reproducers.values()))
    assert load_reproducers(path) == list(nan_report.reproducers.values())


def test_the_reproducer_snippet_runs_as_printed(nan_report):
    snippet = nan_report.reproducers["TC-5"].snippet()
    out = subprocess.run(
        [sys.executable, "-c", snippet],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "TC-5" in out.stdout


def test_a_determinism_failure_has_a_reproducer_that_reruns_the_comparison():
    report = check_env("conformance/envs/mutants.py:IgnoresResetSeed")
    assert {f.clause for f in report.violations} == {"DET-2"}
    repro = report.reproducers["DET-2"]
    assert repro.clause == "DET-2"
    assert len(repro.episodes) <= PROFILES["quick"].det_episodes
    replayed = replay_reproducer(repro)
    assert {f.clause for f in replayed.violations} == {"DET-2"}


def test_a_should_reproducer_replays_strictly_unless_told_otherwise():
    report = check_env("conformance/envs/mutants.py:StepsBeforeReset", strict=True)
    repro = report.reproducers["API-7"]
    assert repro.episodes == ()
    assert replay_reproducer(repro).verdict == "fail"
    lenient = replay_reproducer(repro, strict=False)
    assert lenient.verdict == "pass"
    assert [f.clause for f in lenient.warnings] == ["API-7"]


def test_a_warning_has_no_reproducer_without_strict():
    report = check_env("conformance/envs/mutants.py:StepsBeforeReset")
    assert report.verdict == "pass"
    assert [f.clause for f in report.warnings] == ["API-7"]
    assert report.reproducers == {}


def test_several_reproducers_replay_into_one_report():
    report = check_env("conformance/envs/mutants.py:Unseeded")
    assert set(report.reproducers) == {"DET-1", "DET-2"}
    merged = replay_reproducers(list(report.reproducers.values()))
    assert merged.verdict == "fail"
    assert {f.clause for f in merged.violations} == {"DET-1", "DET-2"}
    assert [c.name for c in merged.checks] == list(ENV_CLAUSES)
    assert merged.meta["replayed"] == 2


def test_a_reproducer_of_a_failed_reset_keeps_the_episode():
    report = check_env("conformance/envs/mutants.py:RaisesInReset")
    repro = report.reproducers["EXC-1"]
    assert repro.episodes == ((),)  # one episode, no step: it failed at its reset
    assert {f.clause for f in replay_reproducer(repro).violations} == {"EXC-1"}


def test_a_hang_is_reported_within_a_few_timeouts_with_its_reproducer():
    started = time.monotonic()
    report = check_env("conformance/envs/mutants.py:HangsForeverInStep", timeout=0.5)
    assert time.monotonic() - started < 30
    assert {f.clause for f in report.violations} == {"TO-1"}
    repro = report.reproducers["TO-1"]
    assert repro.steps == 2  # step 0 returns, step 1 hangs
    assert statuses(report)["DET-1"] == "skip"  # no determinism runs on a hanging env


@pytest.mark.parametrize("mutant", ["ExitsInStep", "SegfaultsInStep"])
def test_a_crash_that_recurs_stops_the_search_with_its_reproducer(mutant):
    report = check_env(f"conformance/envs/mutants.py:{mutant}")
    assert {f.clause for f in report.violations} == {"EXC-1"}
    assert report.meta["runs"] == 2  # the run that crashed and its replay: no shrink attempts
    repro = report.reproducers["EXC-1"]
    assert repro.steps == 2  # step 0 returns, step 1 kills the process
    assert {f.clause for f in replay_reproducer(repro).violations} == {"EXC-1"}


CRASHES_ONCE = """
import os
import sys

sys.path.insert(0, {envs!r})
from reference import ReferenceEnv


class CrashesOnce(ReferenceEnv):
    \"\"\"The env process dies at step 3 of the first run only (the next runs go on).\"\"\"

    def step(self, actions):
        out = super().step(actions)
        if self.t >= 3 and not os.path.exists({mark!r}):
            open({mark!r}, "w").close()
            os._exit(9)
        return out
"""


def test_a_crash_that_does_not_recur_is_reported_alone(tmp_path):
    """Hypothesis finds such an env flaky (its replays draw differently); that is the search's
    business, not a finding: the report has the crash, and no agent error."""
    target = tmp_path / "crashes_once.py"
    target.write_text(
        CRASHES_ONCE.format(envs=str(ROOT / "conformance" / "envs"), mark=str(tmp_path / "m")),
        encoding="utf-8",
    )
    report = check_env(f"{target}:CrashesOnce")
    assert [f.clause for f in report.violations] == ["EXC-1"]
    assert "died during step()" in report.violations[0].message
    assert "EXC-1" in report.reproducers


# -- coverage ----------------------------------------------------------------------------------


def test_the_reference_env_exercises_every_coverage_condition():
    report = check_env("conformance/envs/reference.py:ReferenceEnv")
    coverage = report.meta["coverage"]
    for key in ("termination", "truncation", "departure", "second_episode", "episode_end"):
        assert coverage[key] is True, key
    assert coverage["determinism"] is True
    assert set(statuses(report).values()) == {"pass"}


def test_an_env_that_never_ends_has_its_episode_clauses_not_exercised():
    report = check_env(Endless, profile=SMALL)
    assert report.verdict == "pass"
    checks = {c.name: c for c in report.checks}
    for clause in ("TC-3", "DET-1", "DET-2", "DET-3"):
        assert checks[clause].status.value == "skip", clause
        assert checks[clause].detail.startswith("not exercised"), checks[clause].detail
    assert report.meta["coverage"]["episode_end"] is False
    assert report.meta["coverage"]["determinism"] is True  # ran, but not over whole episodes


# -- determinism of the checker itself ---------------------------------------------------------


def test_the_same_seed_gives_the_same_report():
    first, second = (check_env("conformance/envs/mutants.py:Revives", seed=11) for _ in "ab")
    assert first.findings == second.findings
    assert first.reproducers == second.reproducers
    assert first.checks == second.checks


def test_a_reproducer_is_plain_data():
    repro = Reproducer("x.py:Env", 3, (({"a": np.int64(2)},),), "TC-5", 10)
    again = Reproducer.from_json(repro.to_json())
    assert again == repro
    assert type(again.episodes[0][0]["a"]) is np.int64


def test_the_env_process_and_import_marlspec_need_no_hypothesis():
    code = (
        "import sys\n"
        "sys.modules['hypothesis'] = None\n"
        "import marlspec, marlspec.cli, marlspec.conformance.remote\n"
        "print('ok')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize(
    "options",
    [{"timeout": float("nan")}, {"timeout": 0}, {"build_timeout": float("inf")}, {"seed": 1.5}],
    ids=["timeout-nan", "timeout-0", "build-inf", "seed-float"],
)
def test_check_env_refuses_an_option_that_means_nothing_in_one_line(options):
    # the CLI refused these while parsing; the API took them (a NaN bound never ends a wait)
    with pytest.raises(LoadError, match=next(iter(options))):
        check_env("marlspec.envs.rendezvous:RendezvousEnv", **options)
