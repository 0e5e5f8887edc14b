"""A check that cannot run (exit 2) leaves no report file that says what an earlier run found."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from marlspec.cli import main

GOOD = "marlspec.envs.rendezvous:RendezvousEnv"


@pytest.mark.parametrize(
    "argv",
    [
        ["check", "no_such_module_xyz:Env"],
        ["check-agent", "no_such_module_xyz:make", "--env", GOOD],
        ["check-trace", "MISSING"],
    ],
    ids=["check", "check-agent", "check-trace"],
)
def test_a_load_error_replaces_an_old_passing_junit_file_and_removes_the_old_json(
    tmp_path, capsys, argv
):
    argv = [a.replace("MISSING", str(tmp_path / "missing.jsonl")) for a in argv]
    junit, report = tmp_path / "junit.xml", tmp_path / "report.json"
    junit.write_text('<testsuites tests="1" failures="0" errors="0"/>', encoding="utf-8")
    report.write_text(json.dumps({"verdict": "pass"}), encoding="utf-8")
    code = main([*argv, "--json", str(report), "--junit", str(junit)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1, err
    assert not report.exists()
    root = ET.parse(junit).getroot()
    assert root.attrib["errors"] == "1"
    assert root.attrib["failures"] == "0"
    (error,) = root.iter("error")
    assert error.attrib["message"] in err
