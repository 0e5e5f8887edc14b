"""The replay examples run (in this interpreter, as scripts) and print what docs/replay.md says."""

from __future__ import annotations

import runpy
import sys

from replay_bags import EXAMPLES, ODOMETRY_MAPPING

from marlspec.cli import main


def run_script(name: str, *args: str, monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / name), *args])
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")


def test_record_and_replay_prints_the_same_digest_three_times(tmp_path, capsys, monkeypatch):
    run_script("record_and_replay.py", str(tmp_path), monkeypatch=monkeypatch)
    out = capsys.readouterr().out
    assert "replayed: 150 transitions, verdict pass" in out
    assert "same StepData stream: True" in out
    assert "sqlite3 copy replays alike: sqlite3, True" in out


def test_the_odometry_bag_script_writes_a_bag_the_example_mapping_replays(
    tmp_path, capsys, monkeypatch
):
    bag = tmp_path / "odom"
    run_script("make_odometry_bag.py", str(bag), "--seconds", "2", monkeypatch=monkeypatch)
    assert capsys.readouterr().out.strip() == f"wrote {bag}: 60 /odom messages, sqlite3"
    assert main(["replay", str(bag), "--mapping", str(ODOMETRY_MAPPING)]) == 0
    err = capsys.readouterr().err
    assert "58 transition(s) in 1 episode(s), logged mode, sqlite3 storage" in err
