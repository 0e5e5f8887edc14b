"""Every output option of every command, abused: the verdict, the reports and the exit code
still agree, and no report an earlier run wrote survives an exit 2.

A red team found: a usage error found while the arguments were parsed (``--seed -1``,
``--bogus``, ``--junit -``) or by the clash check returned before stale reports were cleared
(a passing ``r.json`` and ``r.xml`` stayed); ``replay --dump`` overwrote the bag and the
mapping it read, and a ``--json`` naming the dump replaced it; ``--json nodir/x.json``,
``--trace nodir/t.jsonl``, ``--json DIR`` were exit 3 after all the work; a full disk or a
closed stdout was exit 3 (or a report that said pass); ``--json r.json/`` left ``r.json``
saying pass; ``replay --json ''`` exited 0 with no report.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cli_run import marlspec as run_cli

ROOT = Path(__file__).resolve().parent.parent
TRACE = ROOT / "conformance" / "traces" / "pass-one-episode.jsonl"
REFERENCE = f"{ROOT / 'conformance' / 'envs' / 'reference.py'}:ReferenceEnv"
ODOMETRY = ROOT / "examples" / "replay" / "odometry.toml"

STALE_JSON = json.dumps({"verdict": "pass", "stale": True})
STALE_JUNIT = '<testsuites name="marlspec" tests="6" failures="0" errors="0"/>\n'


def marlspec(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return run_cli(*args, cwd=cwd, no_color=True)


def one_line(out: subprocess.CompletedProcess[str]) -> None:
    """Exit 2, one line on stderr, no traceback, no "internal error"."""
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert "internal error" not in out.stderr


def stale_reports(cwd: Path) -> tuple[Path, Path]:
    """An earlier, passing run's r.json and r.xml."""
    report, junit = cwd / "r.json", cwd / "r.xml"
    report.write_text(STALE_JSON, encoding="utf-8")
    junit.write_text(STALE_JUNIT, encoding="utf-8")
    return report, junit


def in_error(junit: Path) -> bool:
    text = junit.read_text(encoding="utf-8")
    return "<error" in text and 'errors="1"' in text


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A half-second odometry bag (mcap) and its mapping, for the replay and bag cases."""
    from replay_bags import write_odometry

    root = tmp_path_factory.mktemp("odom")
    write_odometry(root / "bag", "mcap", seconds=0.5)
    shutil.copy(ODOMETRY, root / "map.toml")
    return root


@pytest.fixture
def work(tmp_path: Path, bag_dir: Path) -> Path:
    """A working directory with ``bag/`` (a directory bag), ``map.toml`` and ``trace.jsonl``."""
    shutil.copytree(bag_dir / "bag", tmp_path / "bag")
    shutil.copy(bag_dir / "map.toml", tmp_path / "map.toml")
    shutil.copy(TRACE, tmp_path / "trace.jsonl")
    return tmp_path


REPLAY = ("replay", "bag", "--mapping", "map.toml")
EXPERIMENT = ("experiment", "action-age", "--out", "exp", "--rates", "50", "--modes", "async")
EXPERIMENT += ("--episodes", "1", "--steps", "5", "--robots", "1")

# -- 1: an exit 2 found while the arguments are parsed clears the reports the line names ------

PARSE_ERRORS = [
    ("check", REFERENCE, "--seed", "-1"),
    ("check", REFERENCE, "--timeout", "inf"),
    ("check", REFERENCE, "--bogus"),
    ("check-agent", "x:y", "--action-budget-ms", "nan"),
    ("check-trace", "trace.jsonl", "--bogus"),
    ("check-trace", "trace.jsonl", "--json", ""),  # only r.xml named (and found)
    ("check-trace", "trace.jsonl", "--junit", "-"),  # only r.json named
]


@pytest.mark.parametrize("argv", PARSE_ERRORS, ids=" ".join)
def test_a_parse_error_clears_the_reports_an_earlier_run_wrote(work, argv):
    report, junit = stale_reports(work)
    named = [] if "--json" in argv else ["--json", "r.json"]
    named += [] if "--junit" in argv else ["--junit", "r.xml"]
    out = marlspec(*argv, *named, cwd=work)
    one_line(out)
    if "--json" in named:
        assert not report.exists()
    if "--junit" in named:
        assert in_error(junit)


@pytest.mark.parametrize(
    "named",
    [("--json=r.json", "--junit=r.xml"), ("--jso", "r.json", "--jun", "r.xml")],
    ids=["equals", "abbreviated"],
)
def test_a_parse_error_finds_the_reports_however_the_options_are_spelled(work, named):
    report, junit = stale_reports(work)
    out = marlspec("check-trace", "trace.jsonl", *named, "--bogus", cwd=work)
    one_line(out)
    assert not report.exists()
    assert in_error(junit)


@pytest.mark.parametrize(
    "argv",
    [
        (*REPLAY, "--timeout", "inf", "--json", "r.json"),
        ("bag", "info", "bag", "--json", "r.json", "--bogus"),
        ("demo", "--seed", "-1", "--json", "r.json"),
        ("demo-ros", "--episodes", "0", "--json", "r.json"),
        ("experiment", "action-age", "--rates", "nan", "--json", "r.json"),
    ],
    ids=["replay", "bag info", "demo", "demo-ros", "experiment"],
)
def test_every_command_clears_its_json_report_on_a_parse_error(work, argv):
    report, _ = stale_reports(work)
    one_line(marlspec(*argv, cwd=work))
    assert not report.exists()


def test_a_parse_error_leaves_an_input_named_as_an_output_alone(work):
    trace = work / "trace.jsonl"
    before = trace.read_bytes()
    out = marlspec("check-trace", "trace.jsonl", "--json", "trace.jsonl", "--bogus", cwd=work)
    one_line(out)
    assert trace.read_bytes() == before
    out = marlspec("check-trace", "trace.jsonl", "--junit", "trace.jsonl", "--bogus", cwd=work)
    one_line(out)
    assert trace.read_bytes() == before


def test_a_clash_clears_the_reports_an_earlier_run_wrote(work):
    report, junit = stale_reports(work)
    out = marlspec(
        "check", REFERENCE, "--json", "r.json", "--junit", "r.xml", "--save-repro", "r.json",
        cwd=work,
    )  # fmt: skip
    one_line(out)
    assert "name the same file" in out.stderr
    assert not report.exists()
    assert in_error(junit)


# -- 2: replay --dump is an output: never over the bag, the mapping or another output ----------


def storage_file(work: Path) -> str:
    return str(next((work / "bag").glob("*.mcap")).relative_to(work))


@pytest.mark.parametrize("victim", ["storage", "bag/metadata.yaml", "map.toml"])
def test_a_dump_over_an_input_of_the_replay_is_refused(work, victim):
    victim = storage_file(work) if victim == "storage" else victim
    before = (work / victim).read_bytes()
    out = marlspec(*REPLAY, "--dump", victim, cwd=work)
    one_line(out)
    assert "--dump" in out.stderr
    assert "is an input of this command" in out.stderr
    assert (work / victim).read_bytes() == before


def test_a_dump_over_a_single_file_bag_is_refused(work):
    bag = storage_file(work)
    before = (work / bag).read_bytes()
    out = marlspec("replay", bag, "--mapping", "map.toml", "--dump", bag, cwd=work)
    one_line(out)
    assert "is an input of this command" in out.stderr
    assert (work / bag).read_bytes() == before


def test_a_report_over_the_bags_metadata_is_refused(work):
    before = (work / "bag" / "metadata.yaml").read_bytes()
    out = marlspec("bag", "info", "bag", "--json", "bag/metadata.yaml", cwd=work)
    one_line(out)
    assert (work / "bag" / "metadata.yaml").read_bytes() == before


def test_a_dump_and_a_report_naming_one_file_are_refused(work):
    out = marlspec(*REPLAY, "--dump", "x.jsonl", "--json", "x.jsonl", cwd=work)
    one_line(out)
    assert "name the same file" in out.stderr
    assert not (work / "x.jsonl").exists()


# -- 3, 4, 5: a path that cannot be written is a usage error before any work ------------------

UNWRITABLE = [
    ("demo", "--episodes", "1", "--trace", "t.jsonl", "--json", "nodir/x.json"),
    ("demo", "--episodes", "1", "--trace", "nodir/t.jsonl"),
    ("demo", "--episodes", "1", "--trace", "adir"),
    ("demo", "--episodes", "1", "--trace", "t.jsonl", "--json", "adir"),
    ("demo", "--episodes", "1", "--trace", "t.jsonl/"),
    ("demo", "--episodes", "1", "--trace", ""),
    ("demo-ros", "--csv", "nodir/x.csv"),
    ("check-trace", "trace.jsonl", "--json", "nodir/x.json"),
    ("check-trace", "trace.jsonl", "--junit", "nodir/x.xml"),
    ("check-trace", "trace.jsonl", "--json", "adir"),
    ("check", REFERENCE, "--save-repro", "nodir/r.json"),
    (*REPLAY, "--json", "nodir/r.json"),
    (*REPLAY, "--json", "adir"),
    (*REPLAY, "--json", ""),
    (*REPLAY, "--json", "r.json/"),
    (*REPLAY, "--dump", "nodir/d.jsonl"),
    (*REPLAY, "--dump", ""),
    (*REPLAY, "--dump", "-"),
    ("bag", "info", "bag", "--json", "nodir/x.json"),
    ("bag", "info", "bag", "--json", "adir"),
    ("bag", "info", "bag", "--json", ""),
    ("bag", "mapping", "bag", "-o", "nodir/m.toml"),
    ("bag", "mapping", "bag", "-o", "adir"),
    ("bag", "mapping", "bag", "--output", ""),
    (*EXPERIMENT, "--json", "adir"),
    (*EXPERIMENT, "--json", "nodir/x.json"),
]


@pytest.mark.parametrize("argv", UNWRITABLE, ids=" ".join)
def test_an_output_that_cannot_be_written_is_refused_before_any_work(work, argv):
    (work / "adir").mkdir()
    out = marlspec(*argv, cwd=work)
    one_line(out)
    option = next(a for a in reversed(argv[:-1]) if a.startswith("-"))
    assert option in out.stderr or "--output" in out.stderr, out.stderr
    assert not (work / "nodir").exists()
    assert not (work / "t.jsonl").exists()  # demo: no trace, nothing ran
    assert not (work / "exp").exists()  # experiment: nothing ran


def test_a_trailing_separator_is_refused_and_the_stale_report_cleared(work):
    report, junit = stale_reports(work)
    out = marlspec("check-trace", "trace.jsonl", "--json", "r.json/", "--junit", "r.xml", cwd=work)
    one_line(out)
    assert "r.json/" in out.stderr
    assert not report.exists()
    assert in_error(junit)


# -- 3: a write that fails at the end is one line, exit 2, and no report that says pass -------

TO_STDOUT = [sys.executable, "-m", "marlspec", "check-trace", "trace.jsonl", "--json", "-"]
TO_STDOUT += ["--junit", "r.xml"]


def test_a_json_report_to_a_full_stdout_is_one_line_and_the_junit_says_error(work):
    _, junit = stale_reports(work)
    with open("/dev/full", "w", encoding="utf-8") as full:
        out = subprocess.run(
            TO_STDOUT,
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            cwd=work,
            check=False,
            timeout=60,
        )
    one_line(out)  # type: ignore[arg-type]
    assert "stdout" in out.stderr
    assert in_error(junit)


def test_a_json_report_to_a_closed_stdout_is_one_line_and_the_junit_says_error(work):
    _, junit = stale_reports(work)
    out = subprocess.run(
        TO_STDOUT,
        stderr=subprocess.PIPE,
        text=True,
        cwd=work,
        check=False,
        timeout=60,
        preexec_fn=lambda: os.close(1),  # what `>&-` does
    )
    one_line(out)  # type: ignore[arg-type]
    assert "stdout" in out.stderr
    assert in_error(junit)


@pytest.mark.parametrize(
    "argv",
    [
        ("check-trace", "trace.jsonl", "--json", "/dev/full", "--junit", "r.xml"),
        ("demo", "--episodes", "1", "--trace", "t.jsonl", "--json", "/dev/full"),
        (*REPLAY, "--json", "/dev/full"),
        (*REPLAY, "--json", "/proc/version"),
        ("bag", "info", "bag", "--json", "/dev/full"),
        ("bag", "mapping", "bag", "-o", "/dev/full"),
    ],
    ids=" ".join,
)
def test_a_report_file_that_fails_at_the_end_is_one_line_exit_2(work, argv):
    _, junit = stale_reports(work)
    out = marlspec(*argv, cwd=work)
    one_line(out)
    if "--junit" in argv:
        assert in_error(junit)


@pytest.mark.parametrize(
    "argv",
    [("bag", "info", "bag"), ("bag", "mapping", "bag"), ("bag", "info", "bag", "--json", "-")],
    ids=" ".join,
)
def test_a_bag_command_whose_stdout_is_full_is_one_line_exit_2(work, argv):
    with open("/dev/full", "w", encoding="utf-8") as full:
        out = subprocess.run(
            [sys.executable, "-m", "marlspec", *argv],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            cwd=work,
            check=False,
            timeout=60,
        )
    one_line(out)  # type: ignore[arg-type]
    assert "stdout" in out.stderr


# -- a second pass of the red team -------------------------------------------------------------


def test_a_junit_to_stdout_writes_no_file_named_dash(work):
    # --junit - is refused; its placeholder went to a file named "-"
    out = marlspec("check-trace", "trace.jsonl", "--junit", "-", cwd=work)
    one_line(out)
    assert not (work / "-").exists()


def test_a_json_that_cannot_be_cleared_does_not_stop_the_junit_being_cleared(work):
    # /proc/version cannot be removed: that error skipped the JUnit file, still saying pass
    _, junit = stale_reports(work)
    argv = ("check-trace", "no-such.jsonl", "--json", "/proc/version", "--junit", "r.xml")
    out = marlspec(*argv, cwd=work)
    one_line(out)
    assert in_error(junit)


def test_the_source_of_a_module_target_is_an_input_not_an_output(work):
    # `check myenv:Env --json myenv.py` removed myenv.py before the child imported it
    source = work / "myenv.py"
    shutil.copy(ROOT / "conformance" / "envs" / "reference.py", source)
    before = source.read_bytes()
    path = os.pathsep.join(p for p in (str(work), os.environ.get("PYTHONPATH", "")) if p)
    env = {**os.environ, "PYTHONPATH": path, "NO_COLOR": "1"}
    for option in ("--json", "--junit"):
        out = subprocess.run(
            [sys.executable, "-m", "marlspec", "check", "myenv:ReferenceEnv", option, "myenv.py"],
            capture_output=True, text=True, cwd=work, env=env, timeout=120, check=False,
        )  # fmt: skip
        one_line(out)
        assert source.read_bytes() == before


CTRL_C_AT_FIRST_CLEARING = """
import sys

class CtrlC:  # Ctrl-C landing as the command first clears its reports (it loads junit then)
    fired = False

    def find_spec(self, name, path=None, target=None):
        if name == "marlspec.conformance.junit" and not CtrlC.fired:
            CtrlC.fired = True
            raise KeyboardInterrupt
        return None

sys.meta_path.insert(0, CtrlC())
sys.argv = ["marlspec", "check-trace", "trace.jsonl", "--json", "r.json", "--junit", "r.xml"]
from marlspec.__main__ import main
sys.exit(main())
"""


def test_ctrl_c_as_the_command_first_clears_its_reports_is_one_line(work):
    # the clearing sat before the handler's try: KeyboardInterrupt's traceback, exit -2
    report, junit = stale_reports(work)
    out = subprocess.run(
        [sys.executable, "-c", CTRL_C_AT_FIRST_CLEARING],
        capture_output=True, text=True, cwd=work, timeout=60, check=False,
    )  # fmt: skip
    assert out.returncode == 130, out.stderr
    assert "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines() == ["marlspec check-trace: interrupted"]
    assert not report.exists()
    assert in_error(junit)


def test_a_report_through_a_dangling_link_is_refused_before_any_work(work):
    (work / "dl.json").symlink_to("/nonexistent/folder/x.json")
    out = marlspec("check-trace", "trace.jsonl", "--json", "dl.json", cwd=work)
    one_line(out)
    assert "a link to '/nonexistent/folder/x.json', whose folder does not exist" in out.stderr


def test_the_cli_ignores_signals_once_its_command_has_ended():
    # a second Ctrl-C while unwinding, or one just after the verdict, ended the process by the
    # signal (exit -2) with reports that said otherwise
    code = (
        "import signal\n"
        "from marlspec.cli import _Stop\n"
        "with _Stop('check', final=True):\n"
        "    pass\n"
        "print(signal.getsignal(signal.SIGINT) is signal.SIG_IGN,"
        " signal.getsignal(signal.SIGTERM) is signal.SIG_IGN)\n"
        "with _Stop('check'):\n"
        "    pass\n"
        "print(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.stdout.split() == ["True", "True", "True"], out.stderr


def test_a_checking_child_that_cannot_be_started_is_one_line_not_a_bug(work):
    # a Python this user may not run gave "internal error: PermissionError (a bug in marlspec)"
    code = (
        "import sys\n"
        "from marlspec.conformance import check_env\n"
        "from marlspec.errors import LoadError\n"
        "sys.executable = '/nonexistent/python3'\n"
        "try:\n"
        "    check_env('marlspec.envs.references:MaskedGrid')\n"
        "except LoadError as err:\n"
        "    print('LoadError', err)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert out.stdout.startswith("LoadError "), out.stderr
    assert "cannot start the checking child" in out.stdout
    assert "/nonexistent/python3" in out.stdout


def test_a_demo_trace_to_a_device_is_refused_not_a_failing_demo(work):
    # demo reads back the trace it wrote: /dev/null failed a correct demo with EV-3, no events
    out = marlspec("demo", "--episodes", "1", "--trace", "/dev/null", cwd=work)
    one_line(out)
    assert "--trace /dev/null: not a regular file" in out.stderr


@pytest.mark.parametrize("option", ["--json", "--junit"])
def test_an_output_option_given_twice_is_refused_and_neither_path_keeps_an_earlier_verdict(
    tmp_path: Path, option: str
) -> None:
    # argparse keeps the last path: the first went on saying what an earlier run found
    suffix = ".json" if option == "--json" else ".xml"
    first, last = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    for path in (first, last):
        path.write_text(STALE_JSON if option == "--json" else STALE_JUNIT, encoding="utf-8")
    out = marlspec("check-trace", str(TRACE), option, first.name, option, last.name, cwd=tmp_path)
    one_line(out)
    assert "given twice" in out.stderr
    for path in (first, last):
        assert not path.exists() if option == "--json" else in_error(path), path


def test_an_unknown_command_clears_the_reports_it_names(tmp_path: Path) -> None:
    report, junit = stale_reports(tmp_path)
    out = marlspec("chek", REFERENCE, "--json", "r.json", "--junit=r.xml", cwd=tmp_path)
    one_line(out)
    assert "invalid choice" in out.stderr
    assert not report.exists()
    assert in_error(junit)


def test_an_unknown_subcommand_of_bag_clears_the_report_it_names(tmp_path: Path) -> None:
    report, _ = stale_reports(tmp_path)
    out = marlspec("bag", "inf", "somebag", "--json", "r.json", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert not report.exists()
