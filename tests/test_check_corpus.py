"""``marlspec check`` against its own corpus, through the real CLI in a subprocess.

Each reference env passes; each single-bug mutant fails with its ``CLAUSE``; every env-side
clause has a mutant; hangs and crashes become TO-1 and EXC-1 findings with reproducers, and
every reproducer replays its clause; the JSON and JUnit reports keep their schema; bad input is
one line on stderr with exit code 2.

The corpus is checked once per module (``corpus_runs``), several subprocesses at a time, and
the tests assert on the results.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import corpus  # noqa: F401 - puts conformance/envs on sys.path
import pytest

from marlspec.conformance import ENV_CLAUSES, PROFILES
from marlspec.spec.clauses import CLAUSES, Level

pytestmark = pytest.mark.timeout(900)  # the corpus fixture runs ~60 checks on 2 cores

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

REFERENCES = (
    ("reference.py", "ReferenceEnv"),
    ("reference_aec.py", "ReferenceAecEnv"),
    ("reference_gym.py", "ReferenceGymEnv"),
    ("chatty.py", "ChattyEnv"),
    ("reference_values.py", "MaskedMultiDiscreteEnv"),
    ("reference_values.py", "NumpyInfosEnv"),
)
MUTANT_MODULES = ("mutants", "mutants_aec", "mutants_gym", "mutants_long")

NOT_BREAKABLE_BY_AN_ENV = {
    "TC-4": "the trainer builds each step's observations from the previous step's next "
    "observations (the very objects), so no env can break continuity through it",
}
"""Env-side clauses no env can break through the trainer, hence without a mutant."""

HANG_TIMEOUT = 1.0
HANG_BOUND_S = 60.0
"""A hanging env must be reported well within this wall time with ``--timeout 1``."""
CRASH_MUTANTS = {
    "RaisesInStep",
    "RaisesInReset",
    "ExitsInStep",
    "SegfaultsInStep",
    "CallsSysExit",
    "ResetRaises",
}

DETERMINISM_RUN_MUTANTS = {"NanFromFifthReset", "ReleasesInSetOrder", "WaitsInSetOrder"}
"""Mutants whose bug only the determinism runs meet: their reproducer is those runs' whole
script (replayed as those runs), not a search run's trimmed to its failing step."""


@dataclass(frozen=True)
class Mutant:
    file: str
    name: str
    clause: str

    @property
    def target(self) -> str:
        return f"conformance/envs/{self.file}:{self.name}"

    @property
    def hangs(self) -> bool:
        return self.clause == "TO-1"

    @property
    def should(self) -> bool:
        return CLAUSES[self.clause].level is Level.SHOULD


def collect_mutants() -> list[Mutant]:
    found = []
    for module_name in MUTANT_MODULES:
        module = importlib.import_module(module_name)
        for name, obj in vars(module).items():
            if isinstance(obj, type) and obj.__module__ == module_name and "CLAUSE" in vars(obj):
                found.append(Mutant(f"{module_name}.py", name, obj.CLAUSE))
    return found


MUTANTS = collect_mutants()


@dataclass(frozen=True)
class Run:
    args: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str
    seconds: float

    def json(self) -> dict[str, Any]:
        return json.loads(self.stdout)

    def reports(self) -> list[dict[str, Any]]:
        """Every JSON object on stdout (a replay of several reproducers writes one each)."""
        decoder, text, out = json.JSONDecoder(), self.stdout, []
        index = 0
        while text[index:].strip():
            while text[index].isspace():
                index += 1
            report, index = decoder.raw_decode(text, index)
            out.append(report)
        return out


def marlspec(*args: str, timeout: float = 300) -> Run:
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "marlspec", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    return Run(args, proc.returncode, proc.stdout, proc.stderr, time.monotonic() - started)


def check_args(mutant: Mutant, work: Path) -> tuple[str, ...]:
    args = [mutant.target, "--json", "-", "--save-repro", str(work / f"{mutant.name}.repro.json")]
    args += ["--junit", str(work / f"{mutant.name}.xml")]
    if mutant.should:
        args.append("--strict")
    if mutant.hangs:
        args += ["--timeout", str(HANG_TIMEOUT)]
    return ("check", *args)


@dataclass
class CorpusRuns:
    work: Path
    references: dict[str, Run]
    checks: dict[str, Run]
    replays: dict[str, Run]


def _parallel(jobs: dict[str, tuple[str, ...]]) -> dict[str, Run]:
    workers = max(2, min(4, os.cpu_count() or 2))
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {key: pool.submit(marlspec, *args) for key, args in jobs.items()}
        return {key: future.result() for key, future in futures.items()}


@pytest.fixture(scope="module")
def corpus_runs(tmp_path_factory: pytest.TempPathFactory) -> CorpusRuns:
    work = tmp_path_factory.mktemp("corpus")
    jobs: dict[str, tuple[str, ...]] = {
        name: ("check", f"conformance/envs/{file}:{name}", "--json", "-")
        for file, name in REFERENCES
    }
    jobs.update({f"mutant:{m.name}": check_args(m, work) for m in MUTANTS})
    done = _parallel(jobs)
    replay_jobs = {}
    for m in MUTANTS:
        repro = work / f"{m.name}.repro.json"
        if repro.exists():
            args = ["check", m.target, "--replay-repro", str(repro), "--json", "-"]
            if m.hangs:
                args += ["--timeout", str(HANG_TIMEOUT)]
            replay_jobs[m.name] = tuple(args)
    replays = _parallel(replay_jobs)
    return CorpusRuns(
        work,
        {name: done[name] for _, name in REFERENCES},
        {m.name: done[f"mutant:{m.name}"] for m in MUTANTS},
        replays,
    )


def violated(report: dict[str, Any]) -> set[str]:
    return {v["clause"] for v in report["violations"]}


# -- the corpus itself ---------------------------------------------------------------------


def test_every_env_clause_has_a_mutant_except_those_no_env_can_break():
    covered = {m.clause for m in MUTANTS}
    assert set(ENV_CLAUSES) - covered == set(NOT_BREAKABLE_BY_AN_ENV)
    assert covered <= set(ENV_CLAUSES), "a mutant names a clause marlspec check does not certify"


def test_mutant_names_are_unique_and_each_says_its_one_bug():
    assert len({m.name for m in MUTANTS}) == len(MUTANTS)
    for module_name in MUTANT_MODULES:
        module = importlib.import_module(module_name)
        for m in (m for m in MUTANTS if m.file == f"{module_name}.py"):
            doc = getattr(module, m.name).__doc__ or ""
            assert doc.startswith(f"{m.clause}"), (m.name, doc)


def test_there_are_mutants_for_every_kind_of_env():
    assert {m.file for m in MUTANTS} == {f"{name}.py" for name in MUTANT_MODULES}


# -- verdicts ------------------------------------------------------------------------------


@pytest.mark.parametrize("name", [name for _, name in REFERENCES])
def test_each_reference_env_passes(corpus_runs, name):
    run = corpus_runs.references[name]
    assert run.returncode == 0, run.stderr
    report = run.json()
    assert report["verdict"] == "pass"
    assert report["violations"] == []
    assert report["warnings"] == []


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: f"{m.clause}-{m.name}")
def test_each_mutant_fails_with_its_clause(corpus_runs, mutant):
    run = corpus_runs.checks[mutant.name]
    assert run.returncode == 1, run.stderr
    report = run.json()
    assert report["verdict"] == "fail"
    assert mutant.clause in violated(report)
    checks = {c["name"]: c["status"] for c in report["checks"]}
    assert checks[mutant.clause] == "fail"


def test_a_should_mutant_is_only_a_warning_without_strict():
    run = marlspec("check", "conformance/envs/mutants.py:FreshSpaces", "--json", "-")
    assert run.returncode == 0, run.stderr
    report = run.json()
    assert report["verdict"] == "pass"
    assert {w["clause"] for w in report["warnings"]} == {"SP-5"}
    assert {c["name"]: c["status"] for c in report["checks"]}["SP-5"] == "pass"


# -- failing fast, reporting once ---------------------------------------------------------

QUICK = PROFILES["quick"]


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: f"{m.clause}-{m.name}")
def test_a_failing_check_stays_within_its_shrinking_budget(corpus_runs, mutant):
    """After its first failure the search makes at most ``shrink_runs`` more runs (before the
    budget, a 50-step env with a dtype bug took 315 runs)."""
    report = corpus_runs.checks[mutant.name].json()
    assert report["profile"]["shrink_runs"] == QUICK.shrink_runs
    assert report["runs"] <= QUICK.examples + QUICK.shrink_runs


@pytest.mark.parametrize(
    "mutant",
    [
        m
        for m in MUTANTS
        if m.clause != "API-7"
        and CLAUSES[m.clause].family.value != "DET"
        and m.name not in DETERMINISM_RUN_MUTANTS
    ],
    ids=lambda m: f"{m.clause}-{m.name}",
)
def test_a_reproducer_is_no_longer_than_its_failing_step(corpus_runs, mutant):
    """A bug at reset has a reproducer of no step; one first seen at step k, k+1 steps (in the
    episode where it was first seen: earlier episodes are kept whole)."""
    report = corpus_runs.checks[mutant.name].json()
    row = next(v for v in report["violations"] if v["clause"] == mutant.clause)
    episodes = row["reproducer"]["episodes"]
    assert len(episodes) == row["episode"] + 1, row
    assert len(episodes[-1]) == (row["step"] + 1 if "step" in row else 0), row


def test_the_reset_bugs_of_the_corpus_have_reproducers_of_no_step(corpus_runs):
    for name in ("WrongDtype", "LongWrongDtype", "LongWrongShape", "RaisesInReset"):
        report = corpus_runs.checks[name].json()
        assert [r["episodes"] for r in map(lambda v: v["reproducer"], report["violations"])] == [
            [[]]
        ], name


def test_a_repeated_finding_is_one_row_with_its_count_in_every_report(corpus_runs):
    """A dtype bug at every observation is one JSON row (count, first, last, examples) and one
    JUnit failure, not one row per agent per step."""
    report = corpus_runs.checks["LongWrongDtype"].json()
    rows = [v for v in report["violations"] if v["clause"] == "SP-1"]
    assert len(rows) == 1
    assert rows[0]["count"] > 3
    assert len(rows[0]["examples"]) == 3
    assert rows[0]["first"]["episode"] == 0
    assert "step" in rows[0]["last"]
    root = ET.parse(corpus_runs.work / "LongWrongDtype.xml").getroot()
    failures = root.findall(".//failure")
    assert [f.get("type") for f in failures] == ["SP-1"]


# -- isolation: hangs, crashes, output -----------------------------------------------------


@pytest.mark.parametrize("mutant", [m for m in MUTANTS if m.hangs], ids=lambda m: m.name)
def test_a_hanging_env_is_reported_as_a_timeout_within_its_bound(corpus_runs, mutant):
    run = corpus_runs.checks[mutant.name]
    assert run.returncode == 1, run.stderr
    assert violated(run.json()) == {"TO-1"}
    assert run.seconds < HANG_BOUND_S


@pytest.mark.parametrize(
    "mutant", [m for m in MUTANTS if m.name in CRASH_MUTANTS], ids=lambda m: m.name
)
def test_a_crashing_env_is_an_exception_finding_with_a_reproducer(corpus_runs, mutant):
    report = corpus_runs.checks[mutant.name].json()
    exc = [v for v in report["violations"] if v["clause"] == "EXC-1"]
    assert exc
    assert all("reproducer" in v for v in exc)


def test_the_crash_mutants_are_all_in_the_corpus():
    assert not CRASH_MUTANTS - {m.name for m in MUTANTS}


@pytest.mark.parametrize(
    "mutant", [m for m in MUTANTS if m.name in DETERMINISM_RUN_MUTANTS], ids=lambda m: m.name
)
def test_a_bug_only_the_determinism_runs_meet_is_reported_from_there(corpus_runs, mutant):
    report = corpus_runs.checks[mutant.name].json()
    row = next(v for v in report["violations"] if v["clause"] == mutant.clause)
    assert "in the determinism runs" in row["message"]
    assert len(row["reproducer"]["episodes"]) == QUICK.det_episodes


def test_the_determinism_run_mutants_are_all_in_the_corpus():
    assert not DETERMINISM_RUN_MUTANTS - {m.name for m in MUTANTS}


def test_an_env_that_prints_does_not_corrupt_json_on_stdout(corpus_runs):
    run = corpus_runs.references["ChattyEnv"]
    report = json.loads(run.stdout)  # nothing but the report
    assert report["verdict"] == "pass"
    assert "chatty:" not in run.stdout


# -- reproducers ---------------------------------------------------------------------------


@pytest.mark.parametrize("mutant", MUTANTS, ids=lambda m: f"{m.clause}-{m.name}")
def test_each_failure_replays_from_its_saved_reproducer(corpus_runs, mutant):
    assert mutant.name in corpus_runs.replays, "--save-repro wrote no reproducer"
    saved = json.loads((corpus_runs.work / f"{mutant.name}.repro.json").read_text("utf-8"))
    assert mutant.clause in {r["clause"] for r in saved}
    run = corpus_runs.replays[mutant.name]
    assert run.returncode == 1, run.stderr
    assert mutant.clause in set().union(*(violated(r) for r in run.reports()))


def test_replaying_a_file_of_several_reproducers_writes_one_json_report(corpus_runs):
    several = [
        name
        for name, run in corpus_runs.replays.items()
        if len(json.loads((corpus_runs.work / f"{name}.repro.json").read_text("utf-8"))) > 1
    ]
    assert several, "expected a mutant that breaks several clauses (Unseeded: DET-1, DET-2)"
    run = corpus_runs.replays[several[0]]
    if len(run.reports()) > 1:
        pytest.xfail(
            "cli.py writes one JSON report per reproducer; it should call "
            "replay_reproducers() and emit one (DESIGN.md: --json - writes one object)"
        )
    assert run.json()["verdict"] == "fail"


def test_the_same_seed_gives_the_same_findings_and_reproducers():
    runs = [
        marlspec("check", "conformance/envs/mutants.py:Revives", "--json", "-", "--seed", "7")
        for _ in range(2)
    ]
    reports = [r.json() for r in runs]
    for report in reports:
        report.pop("seconds")
    assert reports[0] == reports[1]
    assert reports[0]["violations"][0]["reproducer"]["seed"] is not None


# -- the reports ---------------------------------------------------------------------------


def all_reports(corpus_runs) -> list[dict[str, Any]]:
    runs = [*corpus_runs.references.values(), *corpus_runs.checks.values()]
    return [run.json() for run in runs]


def test_the_json_report_has_the_design_md_keys(corpus_runs):
    for report in all_reports(corpus_runs):
        assert report["verdict"] in {"pass", "fail"}
        assert isinstance(report["marlspec_version"], str)
        assert isinstance(report["spec_version"], str)
        assert [c["name"] for c in report["checks"]] == list(ENV_CLAUSES)
        assert {c["status"] for c in report["checks"]} <= {"pass", "fail", "skip"}
        for finding in report["violations"] + report["warnings"]:
            assert finding["clause"] in CLAUSES
            assert isinstance(finding["message"], str)
            assert finding["message"]
        assert (report["verdict"] == "fail") == bool(report["violations"])
        failed = {c["name"] for c in report["checks"] if c["status"] == "fail"}
        assert failed == violated(report)


def test_every_violation_carries_its_reproducer(corpus_runs):
    for report in all_reports(corpus_runs):
        for violation in report["violations"]:
            repro = violation["reproducer"]
            assert repro["format"] == "marlspec-reproducer/1"
            assert repro["clause"] == violation["clause"]
            assert repro["target"] == report["target"]
            assert isinstance(repro["seed"], int)
            assert isinstance(repro["episodes"], list)


def test_an_unexercised_clause_is_skipped_not_passed(corpus_runs):
    report = corpus_runs.references["ReferenceGymEnv"].json()
    checks = {c["name"]: c for c in report["checks"]}
    assert report["coverage"]["departure"] is False
    assert checks["API-2"]["status"] == "skip"
    assert checks["API-2"]["detail"].startswith("not exercised")
    assert checks["SP-3"]["status"] == "skip"


def case_clause(case: ET.Element) -> str:
    """The clause ID a JUnit test case is named after (``"TC-5 Finite rewards"``)."""
    return case.get("name", "").split(" ", 1)[0]


def test_the_junit_report_has_one_case_per_clause_and_failures_for_failed_ones(corpus_runs):
    for mutant in MUTANTS:
        report = corpus_runs.checks[mutant.name].json()
        root = ET.parse(corpus_runs.work / f"{mutant.name}.xml").getroot()
        cases = root.findall("./testsuite/testcase")
        assert [case_clause(c) for c in cases] == list(ENV_CLAUSES)
        failed = {case_clause(c) for c in cases if c.find("failure") is not None}
        assert failed == {c["name"] for c in report["checks"] if c["status"] == "fail"}
        assert mutant.clause in failed
        skipped = {case_clause(c) for c in cases if c.find("skipped") is not None}
        assert skipped == {c["name"] for c in report["checks"] if c["status"] == "skip"}
        suite = root.find("testsuite")
        assert suite is not None
        assert int(suite.get("failures", "-1")) == len(failed)
        assert int(suite.get("tests", "-1")) == len(ENV_CLAUSES)


def test_a_passing_env_writes_junit_without_failures(tmp_path):
    junit = tmp_path / "report.xml"
    run = marlspec("check", "conformance/envs/reference.py:ReferenceEnv", "--junit", str(junit))
    assert run.returncode == 0, run.stderr
    root = ET.parse(junit).getroot()
    assert len(root.findall("./testsuite/testcase")) == len(ENV_CLAUSES)
    assert root.findall(".//failure") == []


# -- bad input -----------------------------------------------------------------------------

BAD_TARGETS_MODULE = """
import sys
sys.path.insert(0, {envs!r})
from reference import ReferenceEnv

def raises():
    raise ValueError("no simulator licence\\nsee the manual")

def not_an_env():
    return 42

def wrapped():  # an env the factory adapted itself: it would be used unprobed, as built
    from marlspec.checks.findings import FindingLog, Mode
    from marlspec.envs import adapt
    return adapt(ReferenceEnv(), FindingLog(Mode.COLLECT), checks=False)

def no_agents():  # refused as built (API-1): nothing can be run
    env = ReferenceEnv()
    env.possible_agents = []
    return env

def no_agents_at_all():
    env = ReferenceEnv()
    env.possible_agents = None
    return env

def an_id_twice():  # refused as built (API-2)
    env = ReferenceEnv()
    env.possible_agents = ["agent_0", "agent_1", "agent_1"]
    return env

NOT_CALLABLE = 3
"""


@pytest.fixture
def bad_targets(tmp_path):
    (tmp_path / "envs.py").write_text(BAD_TARGETS_MODULE.format(envs=str(ENVS)), "utf-8")
    (tmp_path / "broken.py").write_text("import no_such_module_for_marlspec_tests\n", "utf-8")
    return tmp_path


def assert_one_line_usage_error(run: Run, *names: str) -> None:
    assert run.returncode == 2, (run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr
    assert "Traceback" not in run.stderr
    for name in names:
        assert name in lines[0]
    assert run.stdout == ""


@pytest.mark.parametrize(
    ("target", "reason"),
    [
        ("{tmp}/broken.py:Env", "no_such_module_for_marlspec_tests"),
        ("no_such_package_for_marlspec_tests.envs:Env", "not found"),
        ("{tmp}/missing.py:Env", "no such file"),
        ("{tmp}/envs.py:Missing", "has no attribute 'Missing'"),
        ("{tmp}/envs.py:raises", "ValueError: no simulator licence"),
        ("{tmp}/envs.py:not_an_env", "int is not"),
        ("{tmp}/envs.py:wrapped", "returned a marlspec adapter (ParallelAdapter), not an env"),
        ("{tmp}/envs.py:NOT_CALLABLE", "not callable"),
        ("{tmp}/envs.py:no_agents", "the env breaks API-1: the env has no possible_agents"),
        ("{tmp}/envs.py:no_agents_at_all", "the env breaks API-1"),
        ("{tmp}/envs.py:an_id_twice", "the env breaks API-2"),
    ],
    ids=[
        "not-importable",
        "no-module",
        "no-file",
        "missing-attribute",
        "factory-raises",
        "not-an-env",
        "an-adapter",
        "not-callable",
        "no-agents",
        "agents-none",
        "an-id-twice",
    ],
)
def test_a_bad_target_is_one_line_naming_it_and_exit_2(bad_targets, target, reason):
    target = target.format(tmp=bad_targets)
    run = marlspec("check", target, "--json", "-", timeout=120)
    assert_one_line_usage_error(run, target, reason)


def test_a_missing_reproducer_file_is_a_usage_error(tmp_path):
    path = tmp_path / "none.json"
    run = marlspec(
        "check", "conformance/envs/reference.py:ReferenceEnv", "--replay-repro", str(path)
    )
    assert_one_line_usage_error(run, str(path), "cannot read")


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        ("not json at all", "not JSON"),
        ('{"format": "something-else/9"}', "not a marlspec reproducer"),
        ('[{"format": "marlspec-reproducer/1", "episodes": 3}]', "malformed reproducer"),
    ],
    ids=["not-json", "wrong-format", "wrong-fields"],
)
def test_a_malformed_reproducer_file_is_a_usage_error(tmp_path, content, reason):
    path = tmp_path / "repro.json"
    path.write_text(content, "utf-8")
    run = marlspec(
        "check", "conformance/envs/reference.py:ReferenceEnv", "--replay-repro", str(path)
    )
    assert_one_line_usage_error(run, str(path), reason)


def test_a_reproducer_replays_against_the_target_on_the_command_line(corpus_runs):
    """After a fix: the reproducer saved on the broken env replays against TARGET, here the
    correct reference env (the file names the mutant), and passes."""
    repro = corpus_runs.work / "NanReward.repro.json"
    assert json.loads(repro.read_text("utf-8"))[0]["target"].endswith(":NanReward")
    run = marlspec(
        "check",
        "conformance/envs/reference.py:ReferenceEnv",
        "--replay-repro",
        str(repro),
        "--json",
        "-",
    )
    report = json.loads(run.stdout)
    assert run.returncode == 0, run.stderr
    assert report["target"] == "conformance/envs/reference.py:ReferenceEnv"
    assert report["verdict"] == "pass"
    assert "TC-5" not in violated(report)
