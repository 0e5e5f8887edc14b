"""Bad arguments to ``marlspec experiment action-age`` are usage errors: exit 2, one line, no
traceback, and nothing is run or written."""

from __future__ import annotations

import subprocess
import sys

import pytest

from marlspec.cli import main

BAD = {
    "zero rate": ["--rates", "0"],
    "negative rate": ["--rates", "10,-20"],
    "nan rate": ["--rates", "nan"],
    "infinite rate": ["--rates", "10", "--rates", "inf"],
    "not a number": ["--rates", "fast"],
    "unknown mode": ["--modes", "async,eager"],
    "no robots": ["--robots", "0"],
    "no episodes": ["--episodes", "0"],
}


@pytest.mark.parametrize("argv", list(BAD.values()), ids=list(BAD))
def test_a_bad_argument_is_a_usage_error_in_one_line(argv, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as stop:
        main(["experiment", "action-age", *argv, "--out", str(out)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    assert not out.exists()


def test_an_out_that_is_a_file_is_a_usage_error_from_the_real_cli(tmp_path):
    target = tmp_path / "taken"
    target.write_text("not a directory\n", encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "marlspec", "experiment", "action-age", "--out", str(target)],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "taken" in lines[0]
    assert done.stdout == ""
    assert target.read_text(encoding="utf-8") == "not a directory\n"


def test_experiment_without_a_kind_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["experiment"])
    assert stop.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
