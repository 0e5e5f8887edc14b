"""Small promises of ``marlspec replay``: where a mapping's syntax error is, the documented JSON
keys, and a human report at the terminal's width (not broken at 80 in a log)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from replay_bags import ODOMETRY_MAPPING, write_odometry

from marlspec.cli import main

ROOT = Path(__file__).resolve().parent.parent
WHERE = re.compile(r"line (\d+), column (\d+)")


@pytest.fixture(scope="module")
def odom(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("smalls") / ("a_bag_with_a_long_name_" + "x" * 12)
    write_odometry(path, "mcap", seconds=0.5)
    return path


@pytest.mark.parametrize(
    ("name", "text", "line"),
    [
        ("m.toml", 'version = 1\n\n[step]\nrule = "driver\n', 4),
        ("m.yaml", "version: 1\nstep:\n  rule: driver\n  topic: [/odom\nagents: {}\n", 5),
        ("m.yml", "version: 1\nstep: {rule: driver\nx: 1\n", 3),
    ],
)
def test_a_mapping_syntax_error_names_its_line_and_column(tmp_path, capsys, odom, name, text, line):
    pytest.importorskip("yaml")
    mapping = tmp_path / name
    mapping.write_text(text, encoding="utf-8")
    assert main(["replay", str(odom), "--mapping", str(mapping)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    found = WHERE.search(err)
    assert found is not None, err
    assert int(found.group(1)) == line
    assert int(found.group(2)) >= 1


def documented_keys() -> set[str]:
    text = (ROOT / "docs" / "replay.md").read_text(encoding="utf-8")
    start = text.index("The JSON report is the one of")
    paragraph = text[start : text.index("\n\n", start)]
    paragraph = paragraph[: paragraph.index("The human report")]
    names = set(re.findall(r"`([a-z_]+)`", paragraph))
    return names - {"topics", "recorded"}  # values of `kind`, not keys


def test_the_documented_json_keys_are_the_report_keys(capsys, odom):
    assert main(["replay", str(odom), "--mapping", str(ODOMETRY_MAPPING), "--json", "-"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert documented_keys() == set(report) | {"agreement"}  # agreement: evaluation mode only


def run_replay(odom: Path, columns: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    if columns is not None:
        env["COLUMNS"] = columns
    out = subprocess.run(
        [sys.executable, "-m", "marlspec", "replay", str(odom), "--mapping", str(ODOMETRY_MAPPING)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return out.stderr.splitlines()


def test_the_human_report_is_not_broken_at_80_columns_in_a_log(odom):
    lines = run_replay(odom, None)
    verdict = [line for line in lines if line.startswith("PASS ")]
    assert len(verdict) == 1
    assert len(verdict[0]) > 80
    assert verdict[0].endswith("warning(s)")


def test_the_human_report_follows_the_columns_it_is_given(odom):
    lines = run_replay(odom, "60")
    assert all(len(line) <= 60 for line in lines if not line.startswith("StepData digest"))
