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
    # actions edited by hand (the env would be blamed for refusing them, EXC-1)
    "text-action": (
        with_(episodes=[[{"agent_0": "left", "agent_1": 1, "agent_2": 2}]]),
        "episode 0, step 0: the action for 'agent_0' is 'left', not in its action space",
    ),
    "action-out-of-range": (
        with_(episodes=[[{"agent_0": 0, "agent_1": 1, "agent_2": 7}]]),
        "the action for 'agent_2' is 7, not in its action space Discrete(3)",
    ),
    "unknown-agent": (
        with_(episodes=[[{"agent_0": 0}, {"robot_9": 1}]]),
        "episode 0, step 1: the action for 'robot_9' names none of the env's agents",
    ),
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


INT_IDS = """
import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class IntIds(ParallelEnv):
    \"\"\"Agent ids 0 and 1; a NaN reward when agent 0 plays 3 right after agent 1 played 1.\"\"\"

    metadata = {"name": "int_ids"}

    def __init__(self):
        self.possible_agents = [0, 1]
        self.agents = []

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(-1.0, 100.0, (1,), np.float32)

    @functools.cache
    def action_space(self, agent):
        return spaces.Discrete(5)

    def reset(self, seed=None, options=None):
        self.agents, self.t, self.last = list(self.possible_agents), 0, None
        return {a: np.zeros(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        bad = self.last == 1 and int(actions[0]) == 3
        self.last = int(actions[1])
        obs = {a: np.full(1, self.t, np.float32) for a in self.agents}
        rewards = {a: float("nan") if bad else 0.0 for a in self.agents}
        truncs = {a: self.t >= 30 for a in self.agents}
        out = obs, rewards, {a: False for a in self.agents}, truncs, {a: {} for a in self.agents}
        if self.t >= 30:
            self.agents = []
        return out
"""


def test_a_saved_reproducer_replays_its_actions_on_an_env_whose_ids_are_ints(tmp_path, capsys):
    """JSON keys are strings: ``"0"`` is not the env's ``0``, and the replay drew other actions
    than the recorded ones (the finding came at another step, or not at all)."""
    (tmp_path / "int_ids.py").write_text(INT_IDS, encoding="utf-8")
    target = f"{tmp_path / 'int_ids.py'}:IntIds"
    script = [[{"0": 0, "1": 1}, {"0": 3, "1": 0}, {"0": 0, "1": 0}]]
    repro = {**GOOD, "target": target, "episodes": script}
    (tmp_path / "r.json").write_text(json.dumps(repro), encoding="utf-8")
    out = tmp_path / "report.json"
    code = main(["check", target, "--replay-repro", str(tmp_path / "r.json"), "--json", str(out)])
    assert code == 1, capsys.readouterr().err
    report = json.loads(out.read_text(encoding="utf-8"))
    assert [(v["clause"], v["episode"], v["step"]) for v in report["violations"]] == [
        ("TC-5", 0, 1)
    ]


GRAPH_ACTIONS = """
import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class GraphActions(ParallelEnv):
    # Graph actions, read as GraphInstance (action.nodes); a NaN reward at step 2

    metadata = {"name": "graph_actions"}

    def __init__(self):
        self.possible_agents = ["a", "b"]
        self.agents = []

    @functools.cache
    def observation_space(self, agent):
        return spaces.Box(-1.0, 100.0, (1,), np.float32)

    @functools.cache
    def action_space(self, agent):
        return spaces.Graph(node_space=spaces.Box(-1, 1, (2,), np.float32), edge_space=None)

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return {a: np.zeros(1, np.float32) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions):
        self.t += 1
        sizes = {a: float(actions[a].nodes.shape[0]) for a in self.agents}
        obs = {a: np.full(1, self.t, np.float32) for a in self.agents}
        rewards = {a: float("nan") if self.t == 2 else sizes[a] for a in self.agents}
        truncs = {a: self.t >= 5 for a in self.agents}
        out = obs, rewards, {a: False for a in self.agents}, truncs, {a: {} for a in self.agents}
        if self.t >= 5:
            self.agents = []
        return out
"""


def test_a_saved_reproducer_of_graph_actions_replays_them_as_graph_instances(tmp_path, capsys):
    """A GraphInstance was saved as a plain tuple and replayed as one: the env's action.nodes
    raised (EXC-1 at step 0) where the check had found TC-5 at step 1."""
    (tmp_path / "graph_actions.py").write_text(GRAPH_ACTIONS, encoding="utf-8")
    target = f"{tmp_path / 'graph_actions.py'}:GraphActions"
    saved, out = tmp_path / "r.json", tmp_path / "report.json"
    assert main(["check", target, "--save-repro", str(saved)]) == 1
    code = main(["check", target, "--replay-repro", str(saved), "--json", str(out)])
    assert code == 1, capsys.readouterr().err
    report = json.loads(out.read_text(encoding="utf-8"))
    assert {(v["clause"], v["step"]) for v in report["violations"]} == {("TC-5", 1)}


NESTED_GRAPH_ACTIONS = GRAPH_ACTIONS.replace(
    "return spaces.Graph(node_space=spaces.Box(-1, 1, (2,), np.float32), edge_space=None)",
    "return WRAP(spaces.Graph(node_space=spaces.Box(-1, 1, (2,), np.float32), edge_space=None))",
).replace("actions[a].nodes", "PICK(actions[a]).nodes")


@pytest.mark.parametrize(
    ("wrap", "pick"),
    [
        ("lambda g: spaces.Dict({'g': g, 'k': spaces.Discrete(2)})", "lambda act: act['g']"),
        ("lambda g: spaces.Tuple((spaces.Discrete(2), g))", "lambda act: act[1]"),
    ],
    ids=["in-a-dict", "in-a-tuple"],
)
def test_a_graph_action_inside_a_dict_or_tuple_replays_as_a_graph_instance(
    tmp_path, capsys, wrap, pick
):
    """Only a top-level Graph action was rebuilt from the plain tuple a reproducer held: one
    inside a Dict or Tuple action replayed as a tuple (EXC-1, the env's ``.nodes`` raised,
    where the check had found TC-5 at step 1). The encoding tags a GraphInstance itself."""
    source = NESTED_GRAPH_ACTIONS.replace("WRAP(", f"({wrap})(").replace("PICK(", f"({pick})(")
    assert source != GRAPH_ACTIONS
    (tmp_path / "nested_graph.py").write_text(source, encoding="utf-8")
    target = f"{tmp_path / 'nested_graph.py'}:GraphActions"
    saved, out = tmp_path / "r.json", tmp_path / "report.json"
    assert main(["check", target, "--save-repro", str(saved)]) == 1
    assert '"__graph__"' in saved.read_text(encoding="utf-8")
    code = main(["check", target, "--replay-repro", str(saved), "--json", str(out)])
    assert code == 1, capsys.readouterr().err
    report = json.loads(out.read_text(encoding="utf-8"))
    assert {(v["clause"], v["step"]) for v in report["violations"]} == {("TC-5", 1)}


@pytest.mark.parametrize(
    "text",
    ['{"__graph__": [1, 2]}', '{"__graph__": 5}'],
    ids=["two-fields", "not-a-list"],
)
def test_a_hand_edited_graph_action_is_a_malformed_reproducer(tmp_path, capsys, text):
    path = tmp_path / "r.json"
    path.write_text(with_(episodes=[[{"agent_0": json.loads(text)}]]), encoding="utf-8")
    assert main(["check", NAN_REWARD, "--replay-repro", str(path)]) == 2
    assert "malformed reproducer" in capsys.readouterr().err


def test_a_long_reproducer_saved_to_a_file_is_not_printed_too(tmp_path, capsys, monkeypatch):
    """A determinism reproducer of 600 steps printed a 28 kB snippet in the terminal after the
    table, also with --save-repro; now the terminal gets where it was saved and its size, and
    without --save-repro the snippet is printed whole (the only copy: nothing is lost)."""
    from marlspec.conformance import render

    monkeypatch.setattr(render, "LONGEST_SNIPPET", 10)
    monkeypatch.chdir(tmp_path)
    saved = tmp_path / "r.json"
    assert main(["check", NAN_REWARD, "--save-repro", "r.json"]) == 1
    out = capsys.readouterr()
    printed = " ".join((out.out + out.err).split())  # as the terminal's width wrapped it
    assert "saved to r.json" in printed
    assert "too long to print" in printed
    assert "replay_reproducer(repro)" not in printed
    assert json.loads(saved.read_text(encoding="utf-8"))[0]["clause"] == "TC-5"
    assert main(["check", NAN_REWARD]) == 1
    out = capsys.readouterr()
    assert "replay_reproducer(repro)" in out.out + out.err
