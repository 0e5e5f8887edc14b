"""Bad arguments to ``marlspec experiment action-age`` are usage errors: exit 2, one line, no
traceback, and nothing is run or written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from marlspec.cli import main

BAD = {
    "zero rate": ["--rates", "0"],
    "negative rate": ["--rates", "10,-20"],
    "nan rate": ["--rates", "nan"],
    "infinite rate": ["--rates", "10", "--rates", "inf"],
    "not a number": ["--rates", "fast"],
    "rate over the sim's bound": ["--rates", "10,1e9"],
    "rate too slow for a step": ["--rates", "1e-300"],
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


SMALL = ["--modes", "async", "--robots", "1", "--episodes", "1", "--steps", "5"]
SMALL += ["--batch-size", "1", "--hidden", "4", "--rates", "10"]


def test_a_rate_past_the_sims_bounds_is_a_usage_error_before_any_run(tmp_path, capsys):
    from marlspec.experiment import MAX_RATE, MIN_RATE, ExperimentConfig
    from marlspec.ros.config import _MAX_COMMIT_RATE

    assert MAX_RATE == _MAX_COMMIT_RATE  # the sim's own bound, not a copy
    ExperimentConfig(rates=(MAX_RATE,))  # the bound itself is a rate
    for rate in (MAX_RATE * 1.5, 1e9, MIN_RATE, 1e-300):
        out = tmp_path / f"out-{rate:g}"
        with pytest.raises(SystemExit) as stop:
            main(["experiment", "action-age", "--rates", f"{rate:g}", "--out", str(out)])
        assert stop.value.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        assert "at most" in err
        assert "0x" not in err
        assert not out.exists()


def out_problem(out, capsys):
    """Exit code and stderr of the experiment with ``--out out``, which must fail before a run."""
    code = main(["experiment", "action-age", *SMALL, "--out", str(out)])
    return code, capsys.readouterr().err


TAKEN = ["summary.json", "action_age.png", "action_age_async_10hz.csv", ".summary.json.partial"]


@pytest.mark.parametrize("taken", TAKEN)
def test_an_out_file_that_is_a_directory_is_a_usage_error_before_any_run(taken, tmp_path, capsys):
    out = tmp_path / "exp"
    (out / taken).mkdir(parents=True)
    code, err = out_problem(out, capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert taken in err
    assert "a bug" not in err
    assert sorted(p.name for p in out.iterdir()) == [taken]  # nothing run, nothing written


@pytest.mark.parametrize("folder", ["/proc/1", "/sys/kernel"])
def test_an_out_folder_that_takes_no_files_is_a_usage_error_before_any_run(folder, capsys):
    if not Path(folder).is_dir():
        pytest.skip(f"no {folder} here")
    code, err = out_problem(Path(folder), capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert folder in err
    assert "a bug" not in err
