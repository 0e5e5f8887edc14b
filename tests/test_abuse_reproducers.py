"""Reproducer files a red team wrote by hand: each that cannot be replayed as it says is one
line, exit 2, before any env runs. A replay of no episode passed a failing env (every clause
"pass"); a key given twice replaced the episodes with nothing; seeds and step limits were
coerced (``1.9`` ran seed 1, ``-1`` failed a correct env); ``/dev/zero`` was read whole, deep
nesting and huge integers were exit 3, and 100,000 empty episodes ran for minutes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from marlspec.cli import main

ROOT = Path(__file__).resolve().parent.parent
NAN_REWARD = f"{ROOT / 'conformance' / 'envs' / 'mutants.py'}:NanReward"
GOOD = {
    "format": "marlspec-reproducer/1",
    "target": NAN_REWARD,
    "clause": "TC-5",
    "seed": 0,
    "max_steps": 300,
    "episodes": [[{"agent_0": 0, "agent_1": 1, "agent_2": 2}]],
}


def with_(**changes: object) -> str:
    return json.dumps({**GOOD, **changes})


CASES = {
    "no-episode": (with_(episodes=[]), "no episode to replay"),
    "key-twice": (with_()[:-1] + ', "episodes": []}', "the key 'episodes' is given twice"),
    "negative-seed": (with_(seed=-1), "seed must be a whole number"),
    "float-seed": (with_(seed=1.9), "seed must be a whole number"),
    "text-seed": (with_(seed="12"), "seed must be a whole number"),
    "bool-seed": (with_(seed=True), "seed must be a whole number"),
    "negative-limit": (with_(max_steps=-1), "max_steps must be null or"),
    "huge-limit": (with_(max_steps=10**9), "max_steps must be null or"),
    "text-limit": (with_(max_steps="abc"), "max_steps must be null or"),
    "list-clause": (with_(clause=["TC-5"]), "clause must be null or a clause ID"),
    "unknown-clause": (with_(clause="TC-99"), "clause must be null or a clause ID"),
    "many-episodes": (with_(episodes=[[]] * 20_000), "more than the 10000"),
    "deep": ("[" * 5000 + "]" * 5000, "not JSON marlspec can read"),
    "huge-int": ('{"seed": ' + "9" * 5000 + "}", "not JSON marlspec can read"),
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_a_reproducer_that_cannot_be_replayed_as_it_says_is_one_line_exit_2(tmp_path, capsys, case):
    text, why = CASES[case]
    (tmp_path / "r.json").write_text(text, encoding="utf-8")
    code = main(["check", NAN_REWARD, "--replay-repro", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert why in err


@pytest.mark.parametrize("kind", ["device", "fifo"])
def test_a_reproducer_path_that_is_no_regular_file_is_refused_at_once(tmp_path, capsys, kind):
    path = "/dev/zero" if kind == "device" else str(tmp_path / "fifo")
    if kind == "fifo":
        os.mkfifo(path)  # opened, it blocked for good; /dev/zero was read until memory ran out
    assert main(["check", NAN_REWARD, "--replay-repro", path]) == 2
    assert "not a regular file" in capsys.readouterr().err


def test_the_reproducer_as_saved_still_replays_its_failure(tmp_path, capsys):
    (tmp_path / "r.json").write_text(json.dumps([GOOD]), encoding="utf-8")
    code = main(["check", NAN_REWARD, "--replay-repro", str(tmp_path / "r.json"), "--json", "-"])
    report = json.loads(capsys.readouterr().out)
    assert code == 1
    assert [v["clause"] for v in report["violations"]] == ["TC-5"]


def replayed(tmp_path, capsys, target: str, *extra: str, **changes: object) -> tuple[int, dict]:
    (tmp_path / "r.json").write_text(with_(**changes), encoding="utf-8")
    code = main(["check", target, "--replay-repro", str(tmp_path / "r.json"), "--json", "-",
                 *extra])  # fmt: skip
    return code, json.loads(capsys.readouterr().out)


def statuses(report: dict) -> dict[str, str]:
    return {c["name"]: c["status"] for c in report["checks"]}


def test_an_api_7_replay_says_it_checked_nothing_else(tmp_path, capsys):
    # every other row said "pass": TC-5 passed for an env whose rewards are NaN
    code, report = replayed(tmp_path, capsys, NAN_REWARD, clause="API-7")
    rows = statuses(report)
    assert rows["API-7"] == "pass"
    assert rows["TC-5"] == "skip"
    assert {status for name, status in rows.items() if name != "API-7"} == {"skip"}
    assert code == 0  # API-7 does not reproduce: the answer a replay gives


def test_a_run_replay_does_not_pass_api_7_which_only_its_probe_sees(tmp_path, capsys):
    steps_before_reset = NAN_REWARD.replace("NanReward", "StepsBeforeReset")
    code, report = replayed(tmp_path, capsys, steps_before_reset, "--strict")
    assert statuses(report)["API-7"] == "skip"  # it said "pass" for an env that breaks it
    assert code == 0


def test_a_replay_of_a_reset_alone_does_not_pass_what_only_a_step_shows(tmp_path, capsys):
    reference = f"{ROOT / 'conformance' / 'envs' / 'reference.py'}:ReferenceEnv"
    _, report = replayed(tmp_path, capsys, reference, episodes=[[]])
    rows = statuses(report)
    assert {rows[c] for c in ("TC-1", "TC-2", "TC-5", "TC-6", "API-5")} == {"skip"}
