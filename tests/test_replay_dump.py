"""``marlspec replay --dump FILE``: every replayed transition, as JSON Lines or ``.npz``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from replay_bags import ODOMETRY_MAPPING, record_run, write_odometry

from marlspec.cli import main
from marlspec.replay import RosbagReplayEnv
from marlspec.replay.dump import jsonable

EMPTY_SHA256 = "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"


@pytest.fixture(scope="module")
def odom_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("dump")
    bags = {}
    for storage in ("mcap", "sqlite3"):
        bags[storage] = root / storage
        write_odometry(bags[storage], storage, seconds=1.0)
    return bags


def replay_json(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict]:
    code = main(["replay", *argv, "--json", "-"])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_jsonl_dump_holds_every_transition_the_trainer_saw(
    tmp_path, capsys, odom_bags, storage
):
    bag = odom_bags[storage]
    dump = tmp_path / "steps.jsonl"
    code, report = replay_json(
        capsys, str(bag), "--mapping", str(ODOMETRY_MAPPING), "--dump", str(dump)
    )
    assert code == 0
    lines = [json.loads(line) for line in dump.read_text(encoding="utf-8").splitlines()]
    assert len(lines) == report["transitions"]
    # the same transitions as stepping the env with its logged actions
    env = RosbagReplayEnv(bag, ODOMETRY_MAPPING)
    expected = []
    for episode in range(env.num_episodes):
        observations, _ = env.reset(seed=episode)
        step = 0
        while env.agents:
            actions = {a: env.logged_actions()[a] for a in env.agents}
            next_obs, rewards, terms, truncs, _ = env.step(actions)
            expected.append(
                (episode, step, observations, actions, rewards, terms, truncs, next_obs)
            )
            observations, step = next_obs, step + 1
    assert len(expected) == len(lines)
    for line, (episode, step, obs, actions, rewards, terms, truncs, next_obs) in zip(
        lines, expected, strict=True
    ):
        assert (line["episode"], line["step"]) == (episode, step)
        assert line["agents"] == ["robot"]
        assert line["observations"]["robot"] == obs["robot"].tolist()
        assert line["actions"]["robot"] == actions["robot"].tolist()
        assert line["rewards"]["robot"] == rewards["robot"]
        assert line["terminations"] == terms
        assert line["truncations"] == truncs
        assert line["next_observations"]["robot"] == next_obs["robot"].tolist()
        assert line["bag"]["logged_actions"]["robot"] == actions["robot"].tolist()
    times = [line["bag"]["log_time_ns"] for line in lines]
    assert times == sorted(times)
    assert [line["truncations"]["robot"] for line in lines].count(True) == env.num_episodes


def test_the_npz_dump_holds_the_same_arrays(tmp_path, capsys, odom_bags):
    bag = odom_bags["mcap"]
    jsonl, npz = tmp_path / "steps.jsonl", tmp_path / "steps.npz"
    for dump in (jsonl, npz):
        code, _ = replay_json(
            capsys, str(bag), "--mapping", str(ODOMETRY_MAPPING), "--dump", str(dump)
        )
        assert code == 0
    lines = [json.loads(line) for line in jsonl.read_text(encoding="utf-8").splitlines()]
    with np.load(npz) as arrays:
        assert arrays["episode"].tolist() == [line["episode"] for line in lines]
        assert arrays["step"].tolist() == [line["step"] for line in lines]
        assert arrays["index/robot"].tolist() == list(range(len(lines)))
        assert arrays["observation/robot"].shape == (len(lines), 6)
        assert arrays["observation/robot"].tolist() == [
            line["observations"]["robot"] for line in lines
        ]
        assert arrays["action/robot"].tolist() == [line["actions"]["robot"] for line in lines]
        assert arrays["reward/robot"].tolist() == [line["rewards"]["robot"] for line in lines]
        assert arrays["truncated/robot"].dtype == np.bool_


def test_a_recording_dumps_its_recorded_transitions(tmp_path, capsys):
    bag = tmp_path / "rec"
    summary, digest, _ = record_run(bag, episodes=2)
    dump = tmp_path / "steps.jsonl"
    code, report = replay_json(capsys, str(bag), "--dump", str(dump))
    assert code == 0
    assert report["digest"] == digest.hexdigest
    lines = dump.read_text(encoding="utf-8").splitlines()
    assert len(lines) == summary.steps
    first = json.loads(lines[0])
    assert sorted(first["observations"]) == sorted(first["agents"])


def test_a_failed_replay_prints_no_digest_of_nothing_and_writes_no_dump(
    tmp_path, capsys, odom_bags
):
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        ODOMETRY_MAPPING.read_text(encoding="utf-8").replace('"/tf"', '"/absent"'),
        encoding="utf-8",
    )
    dump = tmp_path / "steps.jsonl"
    argv = ["replay", str(odom_bags["mcap"]), "--mapping", str(mapping), "--dump", str(dump)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "BAG-2" in err
    assert EMPTY_SHA256 not in err
    assert "unknown" not in err
    assert not dump.exists()
    code, report = replay_json(capsys, *argv[1:])
    assert code == 1
    assert report["digest"] is None
    assert [v["clause"] for v in report["violations"]] == ["BAG-2"]


def test_a_dump_into_a_missing_directory_is_a_usage_error(tmp_path, capsys, odom_bags):
    argv = ["replay", str(odom_bags["mcap"]), "--mapping", str(ODOMETRY_MAPPING)]
    assert main([*argv, "--dump", str(tmp_path / "no" / "steps.jsonl")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_jsonable_writes_strict_json():
    value = {
        1: np.float32(0.5),
        "a": np.array([[1, 2]], dtype=np.int16),
        "b": (math.nan, math.inf, -math.inf),
        "c": object,
    }
    out = jsonable(value)
    assert json.loads(json.dumps(out, allow_nan=False)) == {
        "1": 0.5,
        "a": [[1, 2]],
        "b": ["NaN", "Infinity", "-Infinity"],
        "c": repr(object),
    }


def test_an_evaluation_replay_dumps_from_its_child(tmp_path, capsys):
    bag = tmp_path / "rec"
    summary, _, _ = record_run(bag, episodes=1)
    agent_file = tmp_path / "agents.py"
    agent_file.write_text(
        "from marlspec import RandomAgent\n\n\ndef make():\n    return RandomAgent(seed=0)\n"
    )
    dump = tmp_path / "steps.jsonl"
    code, report = replay_json(
        capsys, str(bag), "--agent", f"{agent_file}:make", "--dump", str(dump)
    )
    assert code in (0, 1), report
    assert report["transitions"] == summary.steps
    assert len(dump.read_text(encoding="utf-8").splitlines()) == summary.steps


def _stale_report(tmp_path: Path) -> Path:
    report = tmp_path / "r.json"
    report.write_text('{"verdict": "pass"}', encoding="utf-8")
    return report


def test_a_dump_that_cannot_be_written_is_exit_2_not_a_finding_about_the_bag(
    tmp_path, capsys, odom_bags
):
    # the write failed inside the trainer's after_step: "FAIL bag", EXC-3 "callback raised
    # OSError", exit 1, as if the bag were at fault for a full disk
    report = _stale_report(tmp_path)
    bag = str(odom_bags["mcap"])
    code = main(["replay", bag, "--mapping", str(ODOMETRY_MAPPING), "--dump", "/dev/full",
                 "--json", str(report)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.strip().splitlines() == [
        "marlspec replay: cannot write --dump /dev/full: No space left on device"
    ]
    assert not report.exists()


def test_a_dump_the_replays_child_cannot_write_is_exit_2(tmp_path, capsys, odom_bags):
    agent_file = tmp_path / "agents.py"
    agent_file.write_text(
        "from marlspec import RandomAgent\n\n\ndef make():\n    return RandomAgent(seed=0)\n"
    )
    report = _stale_report(tmp_path)
    bag, agent = str(odom_bags["mcap"]), f"{agent_file}:make"
    code = main(["replay", bag, "--mapping", str(ODOMETRY_MAPPING), "--agent", agent,
                 "--dump", "/dev/full", "--json", str(report)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2, err
    assert "cannot write --dump /dev/full" in err
    assert not report.exists()


def test_a_dump_that_fails_mid_run_stops_the_run_and_raises_nothing_into_it():
    from marlspec import RandomAgent, Trainer
    from marlspec.envs.rendezvous import RendezvousEnv
    from marlspec.replay.dump import TransitionDump

    dump = TransitionDump("/dev/full")  # fails when the first buffer's worth is written
    summary = Trainer(RendezvousEnv(max_cycles=200), RandomAgent(seed=0), [dump]).run(
        episodes=5, seed=0
    )
    assert summary.exceptions == ()
    assert dump.error == "cannot write --dump /dev/full: No space left on device"
    assert summary.status.value == "stopped"
    assert summary.stop_reason == "the --dump file could not be written"
    assert 0 < dump.count <= summary.steps
    assert summary.episodes < 5


def test_an_npz_dump_that_cannot_be_saved_says_why_and_raises_nothing(tmp_path):
    from marlspec import RandomAgent, Trainer
    from marlspec.envs.rendezvous import RendezvousEnv
    from marlspec.replay.dump import TransitionDump

    dump = TransitionDump(tmp_path / "gone" / "steps.npz")  # saved at the end: no folder
    summary = Trainer(RendezvousEnv(), RandomAgent(seed=0), [dump]).run(episodes=1, seed=0)
    assert summary.exceptions == ()
    assert "No such file or directory" in (dump.error or "")


def test_a_replay_says_how_far_it_is_on_a_terminal(odom_bags):
    from marlspec.replay import replay_bag
    from marlspec.replay.progress import ReplayProgress

    said: list[str] = []
    result = replay_bag(
        odom_bags["mcap"], ODOMETRY_MAPPING, callbacks=(ReplayProgress(said.append),)
    )
    assert said[0] == "replaying"
    assert said[1] == "replaying episode 0, 0 transition(s) so far"
    assert said[-1] == f"replayed {result.transitions} transition(s); checking what was replayed"


def test_the_status_line_is_drawn_on_a_terminal_only():
    import io

    from rich.console import Console

    from marlspec.conformance.render import status_line

    out = io.StringIO()
    with status_line(Console(file=out, force_terminal=True), "marlspec replay", "reading") as note:
        assert note is not None
        note("replaying episode 3")
    assert "marlspec replay: reading" in out.getvalue()
    with status_line(Console(file=io.StringIO(), force_terminal=False), "x", "y") as note:
        assert note is None  # a log or a pipe: nothing drawn, nothing to call a step
