"""``marlspec check --faults`` on real ROS 2 (rclpy, FastDDS, the built-in sim started by the
check): the correct connector passes the quick profile, and every connector mutant with a known
timeout bug fails with its clause under the one fault kind that shows it."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor

import pytest
from cli_run import marlspec as run_cli

from marlspec.conformance.faults import check_faults
from marlspec.ros.mutants import MUTANTS
from marlspec.ros.schedule import load_schedule


@pytest.mark.timeout(400)
def test_the_correct_connector_passes_the_quick_profile_and_every_face_agrees(tmp_path):
    report, junit = tmp_path / "report.json", tmp_path / "report.xml"
    out = run_cli(
        "check", "marlspec.ros:demo_env", "--faults", "quick", "--json", str(report),
        "--junit", str(junit), timeout=380, no_color=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    data = json.loads(report.read_text(encoding="utf-8"))
    assert data["verdict"] == "pass", data["violations"]
    matrix = {row["fault"]: row for row in data["fault_matrix"]}
    assert set(matrix) == {"delay", "drop", "duplicate", "stall", "crash"}
    assert all(row["recovered"] and row["hangs"] == 0 for row in matrix.values())
    assert all(row["steps"] > 0 for row in matrix.values())
    # every cell's faults fired: the relay counted messages they touched
    assert all(row["exercised"] and row["injected"] > 0 for row in matrix.values()), matrix
    # the stall and the crash outlast step_timeout: the connector ends the step itself
    assert matrix["stall"]["timeouts"] >= 1
    assert matrix["crash"]["timeouts"] >= 1
    statuses = {c["name"]: c["status"] for c in data["checks"]}
    assert {statuses[c] for c in ("TO-1", "ROS-1", "ROS-6", "ROS-7", "EV-2")} == {"pass"}
    root = ET.fromstring(junit.read_text(encoding="utf-8"))
    assert root.get("failures") == "0"
    assert "fault matrix" in out.stderr


@pytest.fixture(scope="module")
def mutant_reports():
    """Every mutant's check, three at a time (each in its own env process, sim, relay and ROS
    domain; most of a check is waiting on timeouts, so they overlap well on two cores)."""
    with ThreadPoolExecutor(max_workers=3) as pool:
        futures = {
            name: pool.submit(check_faults, f"marlspec.ros.mutants:{name}", "quick", kinds=[kind])
            for name, (_, _, kind) in MUTANTS.items()
        }
        return {name: future.result(timeout=600) for name, future in futures.items()}


@pytest.mark.timeout(700)  # the first one waits for all of them
@pytest.mark.parametrize("name", sorted(MUTANTS))
def test_each_connector_mutant_fails_with_its_clause(name, mutant_reports):
    _, clause, _ = MUTANTS[name]
    report = mutant_reports[name]
    failed = {c.name for c in report.checks if c.status == "fail"}
    assert clause in failed, ([str(g) for g in report.groups], report.meta["fault_matrix"])
    assert f"faults {report.meta['fault_matrix'][0]['label']}" in failed
    assert report.reproducers[clause].clause == clause


@pytest.mark.timeout(300)
def test_a_failing_schedule_is_saved_and_replays_to_the_same_clause(tmp_path):
    given, saved = tmp_path / "given.toml", tmp_path / "saved.toml"
    given.write_text('seed = 4\n[[rule]]\ntopic = "*"\nduplicate = 0.5\n', encoding="utf-8")
    target = "marlspec.ros.mutants:duplicates_env"
    out = run_cli(
        "check", target, "--faults", str(given), "--json", "-", "--save-repro", str(saved),
        timeout=280, no_color=True,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr[-3000:]
    data = json.loads(out.stdout)
    assert "ROS-1" in {v["clause"] for v in data["violations"]}
    # the failing cell's schedule, which is what this run replayed: `--faults FILE` again is
    # the same run (a second one is left out to keep the suite's time)
    assert load_schedule(saved) == load_schedule(given)


@pytest.mark.timeout(200)
def test_a_schedule_whose_faults_never_fire_gives_no_verdict(tmp_path):
    # its only cell was "not exercised" and the check exited 0: a CI gate went green on a
    # schedule that checked nothing (a known-broken connector passed it too)
    never = tmp_path / "never.toml"  # a stall far past any episode's end
    never.write_text(
        'seed = 1\n[[rule]]\ntopic = "*"\nstall = { at = 1000000, duration = 2.0 }\n', "utf-8"
    )
    junit = tmp_path / "report.xml"
    junit.write_text('<testsuites name="marlspec" tests="1" failures="0"/>\n', "utf-8")
    out = run_cli(
        "check", "marlspec.ros.mutants:newest_env", "--faults", str(never), "--json", "-",
        "--junit", str(junit), timeout=180, no_color=True,
    )  # fmt: skip
    assert out.returncode == 2, out.stderr[-3000:]
    assert out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert "no fault fired where a step met it" in line
    assert "none of its faults fired (the episode ended before them" in line
    assert ET.fromstring(junit.read_text(encoding="utf-8")).get("errors") == "1"


@pytest.mark.timeout(200)
def test_an_instance_that_cannot_be_built_after_close_fails_the_check(tmp_path):
    # one mild cell: no step times out, so the run builds one instance; the only other build
    # is the ROS-6 probe's after close(), and that one raises: a finding, never a pass
    (tmp_path / "once.py").write_text(
        "from marlspec.ros import demo_env\n\nBUILT = []\n\n\n"
        "def make():\n"
        "    if BUILT:\n"
        '        raise RuntimeError("a second instance cannot be built")\n'
        "    BUILT.append(1)\n"
        "    return demo_env()\n",
        "utf-8",
    )
    mild = tmp_path / "mild.toml"
    mild.write_text('seed = 1\n[[rule]]\ntopic = "*"\ndelay = 0.01\n', "utf-8")
    out = run_cli(
        "check", "once.py:make", "--faults", str(mild), "--json", "-", cwd=tmp_path,
        timeout=180, no_color=True,
    )  # fmt: skip
    assert out.returncode == 1, out.stderr[-3000:]
    data = json.loads(out.stdout)
    assert data["verdict"] == "fail"
    found = [(v["clause"], v["message"]) for v in data["violations"]]
    assert any(
        c == "EXC-1" and "a second instance cannot be built" in m and "after close()" in m
        for c, m in found
    ), found
