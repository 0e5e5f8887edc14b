"""``marlspec experiment action-age``: a short real run on the ROS 2 sim, its CSV, PNG and JSON,
and the summary, table and figure on records built here."""

from __future__ import annotations

import csv
import json
import signal
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from marlspec.experiment import (
    ExperimentConfig,
    RunResult,
    StepRecord,
    csv_columns,
    figure_layout,
    plot_action_age,
)
from marlspec.experiment.action_age import read_records, summarise
from marlspec.experiment.cli import FIGURE_NAME, SUMMARY_NAME, render_table

ROBOTS = ("robot_0", "robot_1", "robot_2")
EPISODES, STEPS = 2, 5


def png_size(path: Path) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk (after checking the signature)."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert head[12:16] == b"IHDR"
    width, height = struct.unpack(">II", head[16:24])
    return width, height


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """One short run through the real CLI: 10 Hz, async, process and sequential, 2 episodes of
    5 steps, a small network (updates start once the first episode is stored)."""
    pytest.importorskip("torch")
    pytest.importorskip("rclpy")
    pytest.importorskip("matplotlib")
    from marlspec.ros.testing import isolated_domain

    out = tmp_path_factory.mktemp("action-age")
    with isolated_domain():
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "marlspec",
                "experiment",
                "action-age",
                "--rates",
                "10",
                "--modes",
                "async,process,sequential",
                "--robots",
                "3",
                "--episodes",
                str(EPISODES),
                "--steps",
                str(STEPS),
                "--hidden",
                "16",
                "--batch-size",
                "2",
                "--update-every",
                "2",
                "--seed",
                "0",
                "--out",
                str(out),
                "--json",
                "-",
            ],
            capture_output=True,
            text=True,
            check=False,
            timeout=240,
        )
    return out, done


def test_the_run_exits_0_and_writes_only_the_json_summary_to_stdout(short_run):
    out, done = short_run
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert summary == json.loads((out / SUMMARY_NAME).read_text(encoding="utf-8"))
    assert "action-age: QMIX" not in done.stderr  # no table (and no bar) in --json - mode
    rows = summary["runs"]
    modes = [(r["mode"], r["rate"]) for r in rows]
    assert modes == [("async", 10.0), ("process", 10.0), ("sequential", 10.0)]
    for row in rows:
        assert row["status"] == "completed"
        assert row["steps"] == EPISODES * STEPS
        assert row["mean_action_age"] >= 1.0
        assert row["p95_action_age"] >= row["mean_action_age"] - 1e-9
        assert row["stability"]["-1"] == EPISODES  # one reset row per episode
        assert sum(row["stability"].values()) == EPISODES * (STEPS + 1)
        assert row["updates"] >= 1  # updates from the second episode on
        assert row["mean_update_ms"] > 0


def test_each_run_has_a_csv_row_per_reset_and_step_that_agrees_with_the_summary(short_run):
    out, done = short_run
    assert done.returncode == 0, done.stderr[-2000:]
    for row in json.loads(done.stdout)["runs"]:
        path = Path(row["csv"])
        assert path.parent == out
        with path.open(newline="", encoding="utf-8") as handle:
            lines = list(csv.reader(handle))
        assert tuple(lines[0]) == csv_columns(ROBOTS)
        assert len(lines) == 1 + EPISODES * (STEPS + 1)
        records = read_records(path)
        resets = [r for r in records if r.step is None]
        assert [r.episode for r in resets] == list(range(EPISODES))
        assert all(r.stability == -1 and not r.ages for r in resets)
        steps = [r for r in records if r.step is not None]
        assert all(set(r.ages) == set(ROBOTS) and min(r.ages.values()) >= 1 for r in steps)
        assert all(r.stability in (0, 1, 2) for r in steps)
        versions = [r.version for r in records]
        assert versions == sorted(versions)  # parameter versions only grow
        assert steps[-1].updates_done >= 1
        again = summarise(records, [], row["rate"])
        assert again["mean_action_age"] == pytest.approx(row["mean_action_age"], abs=1e-3)
        assert {str(k): v for k, v in again["stability"].items()} == row["stability"]


def test_a_completed_run_leaves_no_temporary_file(short_run):
    out, done = short_run
    assert done.returncode == 0, done.stderr[-2000:]
    names = {p.name for p in out.iterdir()}
    csvs = {f"action_age_{mode}_10hz.csv" for mode in ("async", "process", "sequential")}
    assert names == {*csvs, FIGURE_NAME, SUMMARY_NAME}


def test_an_interrupted_experiment_leaves_no_report_that_says_it_completed(tmp_path, domain):
    """Ctrl-C during a run: the earlier experiment's summary and figure are gone (they were
    removed before the first run), its CSV is as it was (the interrupted run's rows went to a
    temporary file, removed), the --json file is gone; exit 130."""
    pytest.importorskip("torch")
    pytest.importorskip("rclpy")
    pytest.importorskip("matplotlib")
    from marlspec.ros.testing import wait_until

    out = tmp_path / "exp"
    out.mkdir()
    earlier = {SUMMARY_NAME: '{"runs": [{"status": "completed"}]}\n', FIGURE_NAME: "png\n"}
    earlier["action_age_async_10hz.csv"] = "the earlier run's rows\n"
    for name, text in earlier.items():
        (out / name).write_text(text, encoding="utf-8")
    report = tmp_path / "exp.json"
    report.write_text("{}\n", encoding="utf-8")
    argv = ["--rates", "10", "--modes", "async", "--robots", "1", "--episodes", "1"]
    argv += ["--steps", "300", "--batch-size", "1", "--hidden", "4"]
    argv += ["--out", str(out), "--json", str(report)]
    run = subprocess.Popen(
        [sys.executable, "-m", "marlspec", "experiment", "action-age", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )

    def rows_written() -> bool:  # the run has reset its env: its rows are being written
        return any(
            "action_age_async" in p.name and len(p.read_bytes().splitlines()) >= 2
            for p in out.iterdir()
        )

    try:
        assert wait_until(rows_written, timeout=60), "the run wrote no row"
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=30)
    finally:
        run.kill()
        run.wait()
    assert run.returncode == 130, err[-2000:]
    assert not report.exists()
    assert sorted(p.name for p in out.iterdir()) == ["action_age_async_10hz.csv"]
    assert (out / "action_age_async_10hz.csv").read_text() == earlier["action_age_async_10hz.csv"]


def test_the_figure_is_a_png_of_one_row_and_a_column_per_mode(short_run):
    out, done = short_run
    assert done.returncode == 0, done.stderr[-2000:]
    layout = figure_layout(1, 3)
    assert png_size(out / FIGURE_NAME) == (layout.width_px, layout.height_px)


# -- on records built here (no ROS) --------------------------------------------------------


def record(episode, step, ages, stability, update=False, version=0):
    return StepRecord(episode, step, 0, ages, stability, update, version, version, 0.0)


def result(mode, rate, records):
    figures = summarise(records, [0.25, 0.35], rate)
    return RunResult(
        mode=mode,
        rate=rate,
        robots=2,
        episodes=2,
        status="completed",
        violations=0,
        updates=2,
        dropped_updates=0,
        wall_s=1.0,
        csv="x.csv",
        records=records,
        **figures,
    )


RECORDS = [
    record(0, None, {}, -1),
    record(0, 0, {"a": 1, "b": 1}, 0),
    record(0, 1, {"a": 3, "b": 1}, 1, update=True, version=1),
    record(0, 2, {"a": 9, "b": 9}, 2, update=True, version=2),
    record(1, None, {}, -1, version=2),
    record(1, 0, {"a": 1, "b": 2}, 1, version=2),
]


def test_the_summary_counts_steps_per_level_and_truncated_episodes():
    figures = summarise(RECORDS, [0.25, 0.35], rate=20.0)
    assert figures["steps"] == 4
    assert figures["mean_action_age"] == pytest.approx(27 / 8)
    assert figures["max_action_age"] == 9
    assert figures["stability"] == {-1: 2, 0: 1, 1: 2, 2: 1}
    assert figures["truncated_episodes"] == 1
    assert figures["mean_update_ms"] == pytest.approx(300.0)
    assert figures["update_periods"] == pytest.approx(6.0)  # 300 ms at 20 Hz


def test_the_figure_has_an_upper_and_a_lower_panel_per_rate_and_mode(tmp_path):
    pytest.importorskip("matplotlib")
    results = [result(m, r, RECORDS) for r in (10.0, 20.0) for m in ("async", "sequential")]
    path = tmp_path / "fig.png"
    layout = plot_action_age(results, (10.0, 20.0), ("async", "sequential"), path)
    assert layout == figure_layout(2, 2)
    assert layout.panels == 8
    assert png_size(path) == (layout.width_px, layout.height_px)


def test_the_table_has_a_row_per_run(tmp_path):
    from rich.console import Console

    console = Console(file=(tmp_path / "t.txt").open("w"), width=120)
    render_table([result("async", 10.0, RECORDS), result("sequential", 20.0, RECORDS)], console)
    console.file.close()
    text = (tmp_path / "t.txt").read_text()
    assert "async" in text
    assert "sequential" in text


def test_the_config_refuses_what_the_cli_refuses():
    for bad, message in (
        ({"rates": (0.0,)}, "rate"),
        ({"rates": (float("nan"),)}, "rate"),
        ({"rates": (float("inf"),)}, "rate"),
        ({"modes": ("eager",)}, "mode"),
        ({"robots": 0}, "robots"),
    ):
        with pytest.raises(ValueError, match=message):
            ExperimentConfig(**bad)


def test_rates_that_print_alike_still_get_a_csv_each():
    config = ExperimentConfig(rates=(10.0, 10.0000001, 1000.0, 1000.0000001), modes=("async",))
    paths = [config.csv_path("async", rate) for rate in config.rates]
    assert len(set(paths)) == 4
    assert paths[0].name == "action_age_async_10hz.csv"  # a short name where it is one rate's
    assert paths[1].name == "action_age_async_10.0000001hz.csv"


def test_a_csv_that_cannot_be_created_is_a_load_error_naming_it(tmp_path):
    from marlspec.errors import LoadError
    from marlspec.experiment import StepLog

    (tmp_path / "file").write_text("", encoding="utf-8")
    with pytest.raises(LoadError, match="file"):
        StepLog(None, ROBOTS, tmp_path / "file" / "run.csv")


def test_a_run_log_takes_its_name_when_finished_and_leaves_the_earlier_file_when_discarded(
    tmp_path,
):
    from marlspec.experiment import StepLog

    path = tmp_path / "run.csv"
    path.write_text("earlier\n", encoding="utf-8")
    log = StepLog(None, ROBOTS, path)
    log.discard()
    assert path.read_text(encoding="utf-8") == "earlier\n"
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]
    log = StepLog(None, ROBOTS, path)
    assert path.read_text(encoding="utf-8") == "earlier\n"  # until the run is over
    log.finish()
    assert read_records(path) == []
    assert [p.name for p in tmp_path.iterdir()] == ["run.csv"]
