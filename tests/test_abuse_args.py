"""Abuse of the command line: every meaningless value is a usage error (exit 2, one line, no
traceback) before any work starts, and a side file that cannot be written loses no report."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from cli_run import marlspec as run_cli

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = f"{ROOT / 'conformance' / 'envs' / 'reference.py'}:ReferenceEnv"


def marlspec(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return run_cli(*args, cwd=cwd, no_color=True)


BAD = [
    ("check", REFERENCE, "--timeout", "inf"),
    ("check", REFERENCE, "--timeout", "nan"),
    ("check", REFERENCE, "--timeout", "-1"),
    ("check", REFERENCE, "--timeout", "1e300"),
    ("check", REFERENCE, "--build-timeout", "inf"),
    ("check", REFERENCE, "--build-timeout", "0"),
    ("check", REFERENCE, "--seed", "-1"),
    ("check", REFERENCE, "--save-repro", "/etc/passwd/repro.json"),
    ("check", REFERENCE, "--junit", "/"),
    ("check", REFERENCE, "--json", "/etc/passwd/report.json"),
    ("check-agent", "x:y", "--timeout", "inf"),
    ("check-agent", "x:y", "--action-budget-ms", "nan"),
    ("check-agent", "x:y", "--action-budget-ms", "0"),
    ("check-agent", "x:y", "--episodes", "-1"),
    ("check-agent", "x:y", "--seed", "-5"),
    ("demo", "--episodes", "-1"),
    ("demo", "--seed", "-1"),
    ("demo", "--trace", "/etc/passwd/trace.jsonl"),
    ("demo-ros", "--episodes", "0"),
    ("demo-ros", "--seed", "-1"),
    ("sim", "--rate", "inf"),
    ("sim", "--rate", "nan"),
    ("sim", "--rate", "-1"),
    ("sim", "--dt", "nan"),
    ("sim", "--dt", "0"),
    ("sim", "--arena", "0.1"),
    ("sim", "--arena", "inf"),
    ("sim", "--robots", "30", "--arena", "1.0"),
    ("sim", "--latency-ms", "nan"),
    ("sim", "--jitter-ms", "inf"),
    ("sim", "--seed", "-1"),
    ("sim", "--prefix", ""),
    ("sim", "--prefix", "9lives_"),
    ("sim", "--prefix", "a/b"),
    ("sim", "--node-name", "bad name!"),
    ("sim", "--node-name", ""),
    ("sim", "--die-at", "-1"),
    ("sim", "--stall-at", "-1"),
    ("sim", "--backwards-at", "-2"),
    ("sim", "--silent", "robot_9"),
]


@pytest.mark.parametrize("argv", BAD, ids=" ".join)
def test_a_meaningless_value_is_a_usage_error_in_one_line(argv, capsys):
    from marlspec.cli import main

    try:
        code = main(list(argv))  # in this process: each is refused before any work starts
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2, (code, err)
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err
    assert "internal error" not in err


def test_the_command_line_itself_exits_2_in_one_line():
    out = marlspec("sim", "--rate", "inf")
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_the_sim_config_refuses_what_the_sim_command_refuses():
    from marlspec.ros.simconfig import SimConfig, SimFaults

    with pytest.raises(ValueError, match="node_name"):
        SimConfig(node_name="bad name!")
    with pytest.raises(ValueError, match="silent"):
        SimConfig(robots=2, faults=SimFaults(silent=("robot_2",)))
    with pytest.raises(ValueError, match="rate"):
        SimConfig(rate=float("nan"))


def test_a_crowded_arena_still_resets(tmp_path):
    import numpy as np

    from marlspec.ros.kinematics import Arena, placement_capacity

    arena = Arena(4, 1.0)  # 4 grid points: random draws alone would search forever
    assert placement_capacity(1.0) == 4
    arena.reset(np.random.default_rng(0))
    xy = arena.xy
    gaps = [np.hypot(*(xy[i] - xy[j])) for i in range(4) for j in range(i)]
    assert min(gaps) >= 2 * arena.radius + 0.2 - 1e-9


BLOCKS_THE_REPRO_PATH = f"""
import sys
from pathlib import Path
sys.path.insert(0, {str(ROOT / "conformance" / "envs")!r})
from reference import ReferenceEnv
blocker = Path(__file__).with_name("blocker")
blocker.rmdir()  # a folder when the command line was checked, a file by the end
blocker.write_text("a file where a folder was expected")

class Env(ReferenceEnv):
    def step(self, actions):
        raise RuntimeError("boom")
"""


def test_an_unwritable_save_repro_is_a_usage_error_and_the_report_is_still_written(tmp_path):
    env = tmp_path / "blocking_env.py"
    env.write_text(BLOCKS_THE_REPRO_PATH, encoding="utf-8")
    report, junit = tmp_path / "report.json", tmp_path / "report.xml"
    (tmp_path / "blocker").mkdir()
    out = marlspec(
        "check",
        f"{env}:Env",
        "--json",
        str(report),
        "--junit",
        str(junit),
        "--save-repro",
        str(tmp_path / "blocker" / "repro.json"),  # writable when parsed; not at the end
    )
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    assert "internal error" not in out.stderr
    written = json.loads(report.read_text(encoding="utf-8"))
    assert written["verdict"] == "fail"
    assert {v["clause"] for v in written["violations"]} == {"EXC-1"}
    assert "EXC-1" in junit.read_text(encoding="utf-8")
