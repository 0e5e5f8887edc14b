"""What the CLI tells a person on stderr cannot change what it tells CI: a broken stderr loses
the human lines, never the exit code the verdict gives, and a user's text is printed as it is.

A red team found: with stderr a pipe nobody reads (``2>&1 | head`` under ``pipefail``) or
``2>/dev/full``, a passing check exited 1 ("violations found") while its JSON said pass and its
JUnit counted no failure (the table's write failed after the reports were written, and the error
handler's own print failed again before it cleared them); a check-agent env path with ``[/x]``
in it was rich markup (exit 3, a passing agent's reports replaced by internal errors),
``[v2]`` vanished from it, ``:thumbs_up:`` in a path became an emoji; a factory's NUL and ESC
reached the terminal raw in the load error's line.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import pytest
from cli_run import marlspec

from marlspec.cli import main

ROOT = Path(__file__).resolve().parent.parent
TRACES = ROOT / "conformance" / "traces"
PASSING = str(TRACES / "pass-one-episode.jsonl")
FAILING = str(TRACES / "fail-ev1-unknown-event.jsonl")
REFERENCE = ROOT / "conformance" / "envs" / "reference.py"

STALE_JSON = json.dumps({"verdict": "pass", "stale": True})
STALE_JUNIT = '<testsuites name="marlspec" tests="6" failures="0" errors="0"/>\n'


@contextmanager
def broken_stderr(how: str) -> Iterator[tuple[Any, Any]]:
    """``(stderr, preexec_fn)`` for a child whose stderr is ``/dev/full`` (every write: ENOSPC),
    a pipe whose reader is gone (``2>&1 | true``: EPIPE) or closed (``2>&-``)."""
    if how == "full":
        with open("/dev/full", "w", encoding="utf-8") as full:
            yield full, None
    elif how == "pipe":
        read, write = os.pipe()
        os.close(read)
        try:
            yield write, None
        finally:
            os.close(write)
    else:
        yield subprocess.DEVNULL, lambda: os.close(2)


def run(*argv: str, cwd: Path, how: str, stdout: IO[str] | None = None) -> int:
    """The real CLI with a broken stderr; its exit code."""
    with broken_stderr(how) as (stderr, preexec):
        return subprocess.run(
            [sys.executable, "-m", "marlspec", *argv],
            stdout=stdout if stdout is not None else subprocess.DEVNULL,
            stderr=stderr,
            preexec_fn=preexec,
            cwd=cwd,
            check=False,
            timeout=120,
        ).returncode


def stale_reports(cwd: Path) -> tuple[Path, Path]:
    """An earlier, passing run's r.json and r.xml."""
    report, junit = cwd / "r.json", cwd / "r.xml"
    report.write_text(STALE_JSON, encoding="utf-8")
    junit.write_text(STALE_JUNIT, encoding="utf-8")
    return report, junit


def junit_counts(junit: Path) -> tuple[int, int]:
    """``(failures, errors)`` of a JUnit file."""
    root = ET.parse(junit).getroot()
    return int(root.attrib["failures"]), int(root.attrib["errors"])


def agree(code: int, report: Path, junit: Path) -> None:
    """The exit code is the verdict's, and the JSON and the JUnit file say that verdict."""
    verdict = json.loads(report.read_text(encoding="utf-8"))["verdict"]
    failures, errors = junit_counts(junit)
    assert errors == 0
    assert (code, verdict, failures > 0) in {(0, "pass", False), (1, "fail", True)}, (
        code,
        verdict,
        failures,
    )


# -- 1: a broken stderr keeps the verdict's exit code ---------------------------------------


@pytest.mark.parametrize(
    ("trace", "how"),
    [(PASSING, "full"), (PASSING, "pipe"), (PASSING, "closed"), (FAILING, "pipe")],
    ids=["pass-full", "pass-pipe", "pass-closed", "fail-pipe"],
)
def test_a_broken_stderr_leaves_check_trace_the_exit_code_of_its_verdict(tmp_path, trace, how):
    report, junit = stale_reports(tmp_path)
    code = run("check-trace", trace, "--json", "r.json", "--junit", "r.xml", cwd=tmp_path, how=how)
    assert code == (0 if trace == PASSING else 1)
    agree(code, report, junit)
    assert "stale" not in report.read_text(encoding="utf-8")


@pytest.mark.parametrize(
    "argv",
    [
        ("check", f"{REFERENCE}:ReferenceEnv", "--profile", "quick"),
        ("check-agent", "marlspec.agents:random_agent", "--env", f"{REFERENCE}:ReferenceEnv"),
    ],
    ids=lambda argv: argv[0],
)
def test_a_passing_check_whose_stderr_pipe_is_gone_exits_0(tmp_path, argv):
    extra = ("--episodes", "2") if argv[0] == "check-agent" else ()
    report, junit = stale_reports(tmp_path)
    code = run(*argv, *extra, "--json", "r.json", "--junit", "r.xml", cwd=tmp_path, how="pipe")
    assert code == 0
    agree(code, report, junit)


def test_a_json_report_lost_with_stdout_and_stderr_both_broken_is_exit_2(tmp_path):
    # the report itself is lost: exit 2, never the verdict's 0 or 1 as if it were delivered
    _, junit = stale_reports(tmp_path)
    with open("/dev/full", "w", encoding="utf-8") as full:
        argv = ("check-trace", PASSING, "--json", "-", "--junit", "r.xml")
        code = run(*argv, cwd=tmp_path, how="full", stdout=full)
    assert code == 2
    assert junit_counts(junit) == (0, 1)


@pytest.mark.parametrize("how", ["full", "pipe"])
def test_a_load_error_with_a_broken_stderr_is_exit_2_and_clears_the_reports(tmp_path, how):
    report, junit = stale_reports(tmp_path)
    argv = ("check-trace", "missing.jsonl", "--json", "r.json", "--junit", "r.xml")
    assert run(*argv, cwd=tmp_path, how=how) == 2
    assert not report.exists()
    assert junit_counts(junit) == (0, 1)


@pytest.mark.parametrize("how", ["full", "pipe", "closed"])
def test_sims_usage_error_with_a_broken_stderr_is_exit_2_with_nothing_on_stdout(tmp_path, how):
    # /dev/full was exit 3; with stderr closed, print(file=None) wrote the error to stdout
    with open(tmp_path / "out", "w", encoding="utf-8") as out:
        assert run("sim", "--rate", "nan", cwd=tmp_path, how=how, stdout=out) == 2
    assert (tmp_path / "out").read_text(encoding="utf-8") == ""


def test_the_sims_banner_on_a_broken_stderr_leaves_a_clean_stop_exit_0(monkeypatch):
    # marlspec sim 2>/dev/full was exit 3: its banner's print raised once the node had started
    import signal

    from marlspec.ros import sim
    from marlspec.ros.simconfig import SimConfig

    class CtrlCOnceStarted:
        """Stands in for the ROS node: the user stops the sim as soon as it runs."""

        stopped = False

        def __init__(self, config: SimConfig) -> None:
            pass

        def start(self) -> None:
            signal.raise_signal(signal.SIGINT)

        def close(self) -> None:
            pass

    monkeypatch.setattr(sim, "SimNode", CtrlCOnceStarted)
    with open("/dev/full", "w", encoding="utf-8") as full:
        monkeypatch.setattr(sys, "stderr", full)
        assert sim.serve(SimConfig(robots=1)) == 0
        monkeypatch.undo()


def test_refused_outputs_with_a_broken_stderr_are_exit_2_and_clear_the_report(tmp_path):
    report, _ = stale_reports(tmp_path)
    argv = ("check-trace", PASSING, "--json", "r.json", "--junit", "r.json")
    assert run(*argv, cwd=tmp_path, how="pipe") == 2
    assert not report.exists()


class BrokenStream(io.TextIOBase):
    """A stderr that refuses every write (as a pipe whose reader is gone does)."""

    def write(self, text: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")

    def fileno(self) -> int:
        raise io.UnsupportedOperation("no descriptor")


@pytest.mark.parametrize(
    ("raised", "code"), [(RuntimeError("boom"), 3), (SystemExit(0), 3)], ids=["error", "exit"]
)
def test_an_internal_error_with_a_broken_stderr_is_exit_3_and_clears_the_reports(
    tmp_path, monkeypatch, raised, code
):
    import marlspec.cli as cli

    def broken(args: object) -> int:
        raise raised

    monkeypatch.setattr(cli, "_check_trace", broken)
    report, junit = stale_reports(tmp_path)
    monkeypatch.setattr(sys, "stderr", BrokenStream())
    argv = ["check-trace", PASSING, "--json", str(report), "--junit", str(junit)]
    assert main(argv) == code
    assert not report.exists()
    assert junit_counts(junit) == (0, 1)


# -- 2: a user's text is no markup and no emoji code -----------------------------------------


@pytest.mark.parametrize("folder", ["b[/x]", "env[v2]"])
def test_brackets_in_check_agents_env_path_are_printed_as_they_are(tmp_path, folder):
    (tmp_path / folder).mkdir(parents=True)  # b[/x] is b[ and in it x]
    shutil.copy(REFERENCE, tmp_path / folder / "env.py")
    env = f"{folder}/env.py:ReferenceEnv"
    argv = ("check-agent", "marlspec.agents:random_agent", "--env", env, "--episodes", "2")
    out = marlspec(*argv, "--json", "r.json", "--junit", "r.xml", cwd=tmp_path, no_color=True)
    assert out.returncode == 0, out.stderr
    agree(out.returncode, tmp_path / "r.json", tmp_path / "r.xml")
    assert f"{env}: get_action p50" in out.stderr


def test_brackets_in_the_demos_trace_path_are_printed_as_they_are(tmp_path):
    """``marlspec demo --trace 'b[/x]/t.jsonl'`` printed its trace line as markup: exit 3."""
    (tmp_path / "b[/x]").mkdir(parents=True)
    out = marlspec("demo", "--episodes", "1", "--trace", "b[/x]/t.jsonl", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "trace: b[/x]/t.jsonl (" in out.stderr


def test_an_emoji_code_in_a_path_is_printed_as_it_is(tmp_path):
    shutil.copy(PASSING, tmp_path / "t:thumbs_up:.jsonl")
    out = marlspec("check-trace", "t:thumbs_up:.jsonl", cwd=tmp_path, no_color=True)
    assert out.returncode == 0, out.stderr
    assert "t:thumbs_up:.jsonl" in out.stderr


# -- 3: an error's line is one printable line ------------------------------------------------

WEIRD = 'def factory():\n    raise RuntimeError("x\\x00y\\x1b[31mRED")\n'


def one_printable_line(stderr: str) -> None:
    assert len(stderr.splitlines()) == 1, stderr
    assert stderr.endswith("\n")
    assert stderr[:-1].isprintable(), repr(stderr)


def test_control_characters_of_a_factorys_error_are_escaped_in_the_load_error_line(tmp_path):
    (tmp_path / "weird.py").write_text(WEIRD, encoding="utf-8")
    out = marlspec("check", "weird.py:factory", cwd=tmp_path, no_color=True)
    assert out.returncode == 2, out.stderr
    one_printable_line(out.stderr)
    assert "x\\x00y\\x1b[31mRED" in out.stderr


def test_control_characters_of_a_trace_path_are_escaped_in_the_load_error_line(tmp_path):
    out = marlspec("check-trace", "t\x1b[8m\u2028.jsonl", cwd=tmp_path, no_color=True)
    assert out.returncode == 2, out.stderr
    one_printable_line(out.stderr)
    assert "t\\x1b[8m\\u2028.jsonl" in out.stderr


def test_an_internal_errors_message_is_one_printable_line(tmp_path, monkeypatch, capsys):
    import marlspec.cli as cli

    def broken(args: object) -> int:
        raise RuntimeError("first\nsecond\x1b[2J\x00")

    monkeypatch.setattr(cli, "_check_trace", broken)
    assert main(["check-trace", PASSING]) == 3
    err = capsys.readouterr().err
    one_printable_line(err)
    assert "first\\nsecond\\x1b[2J\\x00" in err


def test_printable_escapes_what_repr_escapes_and_keeps_the_rest():
    from marlspec.outputs import printable

    assert printable("é ok [b] \\") == "é ok [b] \\"
    assert printable("a\x00\x1b\t\n\u2028\udcff") == "a\\x00\\x1b\\t\\n\\u2028\\udcff"
