"""The agent corpus through the real CLI: references pass, each mutant fails with its clause.

Every case is one ``python -m marlspec check-agent TARGET --json - --junit PATH`` process; the
cases this session selected run concurrently (a thread pool waiting on subprocesses), once per
module, and each test reads its case's outcome. Each case is given a file to beat in
(``BEAT_VAR``): a process the case left that still writes it after the case has outlived it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from marlspec.conformance.agent_check import AGENT_CLAUSES
from marlspec.conformance.targets import load_target
from marlspec.envs.references import REFERENCE_ENVS

pytestmark = pytest.mark.timeout(300)

ROOT = Path(__file__).resolve().parent.parent
AGENTS = "conformance/agents"


def load_quietly(target: str):
    """``load_target`` without leaving the file's folder on ``sys.path``: the checks of other
    test modules hand ``sys.path`` to their child processes, where this folder's ``mutants``
    would shadow ``conformance/envs/mutants.py``."""
    saved = list(sys.path)
    try:
        return load_target(target)
    finally:
        sys.path[:] = saved


MUTANTS = load_quietly(f"{AGENTS}/mutants.py:MUTANTS")
BEAT_VAR = load_quietly(f"{AGENTS}/mutants.py:BEAT_VAR")
BAD_INPUTS = load_quietly(f"{AGENTS}/bad_input.py:BAD_INPUTS")
CLAUSE_OF = {f"mutant-{m.__name__}": m.CLAUSE for m in MUTANTS}
REFERENCES = {
    "random_agent": "marlspec.agents:random_agent",
    "q_learner": f"{AGENTS}/learner.py:q_learner",
}
WORKERS = max(2, os.cpu_count() or 2)


@dataclass(frozen=True)
class Case:
    target: str
    args: tuple[str, ...] = ()


@dataclass(frozen=True)
class Outcome:
    code: int
    stdout: str
    stderr: str
    seconds: float
    junit: Path
    outlived: bool
    """Whether a process the case left (one that writes ``BEAT_VAR``'s file) went on after it."""

    @property
    def report(self) -> dict:
        return json.loads(self.stdout)

    @property
    def clauses(self) -> set[str]:
        return {v["clause"] for v in self.report["violations"]}


CASES: dict[str, Case] = {
    **{f"reference-{name}": Case(target) for name, target in REFERENCES.items()},
    **{f"mutant-{m.__name__}": Case(f"{AGENTS}/mutants.py:{m.__name__}", m.ARGS) for m in MUTANTS},
    **{f"bad-{name}": Case(f"{AGENTS}/bad_input.py:{name}") for name in BAD_INPUTS},
    "bad-no-such-file": Case(f"{AGENTS}/no_such_file.py:factory"),
}


def beats(path: Path) -> bool:
    """Whether something still writes ``path`` (a live hopper does every few ms): a bounded look
    for an absence, 0.5 s, only where something wrote it during the case."""
    if not path.exists():
        return False
    seen = path.read_bytes()
    for _ in range(10):
        time.sleep(0.05)
        if path.read_bytes() != seen:
            return True
    return False


def run_case(case: Case, junit: Path) -> Outcome:
    command = [
        sys.executable,
        "-m",
        "marlspec",
        "check-agent",
        case.target,
        "--json",
        "-",
        "--junit",
        str(junit),
        "--episodes",
        "2",
        *case.args,
    ]
    beat = junit.with_suffix(".beat")
    started = time.perf_counter()
    result = subprocess.run(
        command,
        cwd=ROOT,
        env={**os.environ, BEAT_VAR: str(beat)},
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    seconds = time.perf_counter() - started
    return Outcome(
        result.returncode, result.stdout, result.stderr, seconds, junit, outlived=beats(beat)
    )


@pytest.fixture(scope="module")
def outcomes(request, tmp_path_factory) -> dict[str, Outcome]:
    """Runs the selected cases of this module concurrently, once."""
    selected = {
        item.callspec.params["case"]
        for item in request.session.items
        if item.module is request.module
        and hasattr(item, "callspec")
        and "case" in item.callspec.params
    }
    folder = tmp_path_factory.mktemp("junit")
    with ThreadPoolExecutor(WORKERS) as pool:
        futures = {
            name: pool.submit(run_case, CASES[name], folder / f"{name}.xml") for name in selected
        }
        return {name: future.result() for name, future in futures.items()}


def cases(prefix: str) -> list[str]:
    return [name for name in CASES if name.startswith(prefix)]


# -- references ---------------------------------------------------------------------------------


@pytest.mark.parametrize("case", cases("reference-"))
def test_a_reference_agent_passes_every_clause(case, outcomes):
    outcome = outcomes[case]
    assert outcome.code == 0, outcome.stdout + outcome.stderr
    report = outcome.report
    assert report["verdict"] == "pass"
    assert report["violations"] == []
    statuses = {c["name"]: c["status"] for c in report["checks"]}
    assert sorted(statuses) == sorted(AGENT_CLAUSES)
    assert "fail" not in statuses.values()


@pytest.mark.parametrize("case", ["reference-q_learner"])
def test_the_learning_reference_exercises_flush_determinism_and_state(case, outcomes):
    statuses = {c["name"]: c["status"] for c in outcomes[case].report["checks"]}
    assert all(status == "pass" for status in statuses.values()), statuses


@pytest.mark.parametrize("case", cases("reference-"))
def test_the_report_gives_get_action_latency_per_bundled_env(case, outcomes):
    latency = outcomes[case].report["latency_ms"]
    assert sorted(latency) == sorted(REFERENCE_ENVS)
    for stats in latency.values():
        assert stats["actions"] > 0
        assert 0 <= stats["get_action_p50"] <= stats["get_action_p99"]
        assert stats["hooks_p50"] <= stats["hooks_p99"]


# -- mutants ------------------------------------------------------------------------------------


def test_every_agent_clause_has_a_mutant():
    assert {m.CLAUSE for m in MUTANTS} == set(AGENT_CLAUSES)


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: m.__name__)
def test_each_mutant_names_its_one_bug_and_its_clause(mutant):
    assert mutant.CLAUSE in AGENT_CLAUSES
    assert (mutant.__doc__ or "").startswith(f"{mutant.CLAUSE}: ")


@pytest.mark.parametrize("case", cases("mutant-"))
def test_a_mutant_fails_with_exactly_its_clause(case, outcomes):
    outcome = outcomes[case]
    clause = CLAUSE_OF[case]
    assert outcome.code == 1, outcome.stdout + outcome.stderr
    assert outcome.report["verdict"] == "fail"
    assert outcome.clauses == {clause}
    statuses = {c["name"]: c["status"] for c in outcome.report["checks"]}
    assert statuses[clause] == "fail"


@pytest.mark.parametrize("case", cases("mutant-"))
def test_each_violation_carries_a_reproducer_command(case, outcomes):
    for violation in outcomes[case].report["violations"]:
        reproducer = violation["reproducer"]
        assert reproducer["command"].startswith(f"marlspec check-agent {CASES[case].target} ")
        assert reproducer["seed"] == 0


@pytest.mark.parametrize("case", ["mutant-HangsInGetAction"])
def test_a_hanging_get_action_is_reported_where_it_hung_and_the_check_goes_on(case, outcomes):
    outcome = outcomes[case]
    hangs = [v for v in outcome.report["violations"] if v["clause"] == "TO-2"]
    assert len(hangs) == len(REFERENCE_ENVS)  # one per env: each hang ends only that env
    assert {(v["episode"], v["step"]) for v in hangs} == {(0, 2)}
    # and where: the agent's own frame, from the hung child's stacks
    assert all("get_action (agents/mutants.py:" in v["message"] for v in hangs), hangs
    assert outcome.seconds < 60


@pytest.mark.parametrize("case", ["mutant-SlowPolicy"])
def test_the_slow_mutant_is_over_the_budget_in_the_latency_figures(case, outcomes):
    outcome = outcomes[case]
    budget = outcome.report["action_budget_ms"]
    assert all(s["get_action_p99"] > budget for s in outcome.report["latency_ms"].values())


@pytest.mark.parametrize("case", ["mutant-AnswersForDeparted"])
def test_answering_for_departed_ids_fails_on_every_bundled_env(case, outcomes):
    """The references force a departure in every episode, whatever the policy does."""
    messages = [v["message"] for v in outcomes[case].report["violations"]]
    assert {m.partition("]")[0].lstrip("[") for m in messages} == set(REFERENCE_ENVS)


@pytest.mark.parametrize("case", ["mutant-NoopWhenForced"])
def test_a_forced_one_legal_action_mask_is_offered_and_checked(case, outcomes):
    violations = outcomes[case].report["violations"]
    envs = {v["message"].partition("]")[0].lstrip("[") for v in violations}
    assert {"masked_grid", "dict_multi"} <= envs
    assert all(v["step"] % 4 == 2 for v in violations)


@pytest.mark.parametrize(
    ("case", "why"),
    [
        ("mutant-ForkedLearnerRunsOn", "not the checked process"),
        ("mutant-SaysFinishedFirst", "it said it had finished before the results of"),
    ],
)
def test_a_lie_on_the_checkers_channel_is_exc2_for_that_lie(case, why, outcomes):
    """Any crash is EXC-2: the reason shows it is the lie's (the copy's write, the early
    "finished"), on every bundled env."""
    messages = [v["message"] for v in outcomes[case].report["violations"]]
    assert len(messages) == len(REFERENCE_ENVS), messages
    assert all(why in message for message in messages), messages


@pytest.mark.parametrize("case", ["mutant-KeepsReplacingItself"])
def test_a_process_that_keeps_replacing_itself_does_not_outlive_its_check(case, outcomes):
    outcome = outcomes[case]
    assert outcome.junit.with_suffix(".beat").exists(), "the hopper never ran"
    assert not outcome.outlived, "the hopper outlived the check"


# -- bad input ----------------------------------------------------------------------------------


@pytest.mark.parametrize("case", cases("bad-"))
def test_bad_input_exits_2_with_one_line_and_no_traceback(case, outcomes):
    outcome = outcomes[case]
    assert outcome.code == 2, outcome.stderr
    assert outcome.stdout == ""
    lines = outcome.stderr.splitlines()
    assert len(lines) == 1, outcome.stderr
    assert lines[0].startswith("marlspec check-agent: ")
    assert "Traceback" not in outcome.stderr
    attribute = CASES[case].target.rpartition(":")[2]
    if attribute in BAD_INPUTS:
        assert BAD_INPUTS[attribute] in lines[0]


# -- JUnit --------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", cases("reference-") + cases("mutant-"))
def test_the_junit_report_parses_with_one_case_per_clause(case, outcomes):
    outcome = outcomes[case]
    suite = ET.parse(outcome.junit).getroot().find("testsuite")
    assert suite is not None
    testcases = suite.findall("testcase")
    assert [t.get("name").split()[0] for t in testcases] == list(AGENT_CLAUSES)
    failed = {t.get("name").split()[0] for t in testcases if t.find("failure") is not None}
    assert failed == outcome.clauses
    assert int(suite.get("failures")) == len(failed)
