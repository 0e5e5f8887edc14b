"""Definitions that override a bag's own (``--types``, ``--prefer-typestore``; BAG-11).

The bags are written by rosbags in tmp_path the way rosbag2's sqlite3 ``talker`` test bag is:
``rcl_interfaces/msg/Log`` stored as the stub ``uint8 level``, the messages full ``Log``s.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from replay_bags import LOG_MAPPING, LOG_TYPE, log_msg_tree, stub_log_bag, write_bag

from marlspec.cli import main
from marlspec.replay import TypeChoice, replay_bag


def mapping(tmp: Path) -> Path:
    path = tmp / "log.toml"
    path.write_text(LOG_MAPPING, encoding="utf-8")
    return path


def observed(dump: Path) -> list[list[float]]:
    lines = dump.read_text(encoding="utf-8").splitlines()
    return [json.loads(line)["observations"]["robot"] for line in lines]


def replay_json(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict]:
    code = main(["replay", *argv, "--json", "-"])
    return code, json.loads(capsys.readouterr().out)


def test_the_stub_definition_alone_fails_the_replay(tmp_path):
    # the stub has no field `line` (BAG-2); mapped by `level` alone, the stub reads one byte
    # of a longer message and rosbags refuses it (BAG-1): the replay fails, no garbage numbers
    bag = stub_log_bag(tmp_path / "talker")
    result = replay_bag(bag, mapping(tmp_path))
    assert [f.clause for f in result.findings] == ["BAG-2"]
    level_only = tmp_path / "level.toml"
    level_only.write_text(LOG_MAPPING.replace('"level", "line"', '"level"'), encoding="utf-8")
    result = replay_bag(bag, level_only)
    assert [f.clause for f in result.findings] == ["BAG-1"]
    assert "does not deserialize" in result.findings[0].message
    assert result.transitions == 0


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_prefer_typestore_replays_the_real_messages_with_a_bag_11_warning(
    tmp_path, capsys, storage
):
    bag = stub_log_bag(tmp_path / "talker", storage=storage)
    dump = tmp_path / "steps.jsonl"
    code, out = replay_json(
        capsys, str(bag), "--mapping", str(mapping(tmp_path)), "--prefer-typestore",
        "--dump", str(dump),
    )  # fmt: skip
    assert code == 0
    assert out["violations"] == []
    assert [f["clause"] for f in out["warnings"]] == ["BAG-11"]
    assert LOG_TYPE in out["warnings"][0]["message"]
    assert out["transitions"] == 4
    assert observed(dump) == [[20.0, 7.0 + i] for i in range(4)]


def _real_definition_digest(tmp: Path) -> str:
    """The digest of the same messages in a bag that stores the real definition."""
    from replay_bags import JAZZY  # the messages of stub_log_bag, re-written with full defs

    stub = stub_log_bag(tmp / "stub_for_real")
    from rosbags.rosbag2 import Reader

    with Reader(stub) as reader:
        messages = [
            (c.topic, LOG_TYPE, t, JAZZY.deserialize_cdr(d, LOG_TYPE))
            for c, t, d in reader.messages()
        ]
    real = write_bag(tmp / "real", messages, storage="sqlite3")
    result = replay_bag(real, mapping(tmp))
    assert result.findings == ()
    return result.digest


@pytest.mark.parametrize("form", ["directory", "file"])
def test_msg_files_override_the_stub(tmp_path, form):
    tree = log_msg_tree(tmp_path / "msgs")
    path = tree if form == "directory" else tree / "rcl_interfaces" / "msg" / "Log.msg"
    result = replay_bag(
        stub_log_bag(tmp_path / "talker"), mapping(tmp_path), types=TypeChoice((path,))
    )
    assert [f.clause for f in result.findings] == ["BAG-11"]
    assert "the given .msg files" in result.findings[0].message
    assert result.digest == _real_definition_digest(tmp_path)


def test_a_definition_that_agrees_gives_no_finding(tmp_path):
    digest = _real_definition_digest(tmp_path)
    real = tmp_path / "real"
    for choice in (TypeChoice(prefer_typestore=True), TypeChoice((log_msg_tree(tmp_path / "m"),))):
        result = replay_bag(real, mapping(tmp_path), types=choice)
        assert result.findings == ()
        assert result.digest == digest


def test_evaluation_mode_passes_the_choice_to_its_child(tmp_path, capsys):
    agent = tmp_path / "agent.py"
    agent.write_text(
        "class Agent:\n    def get_action(self, request):\n"
        "        return {a: 0 for a in request.agents}\n",
        encoding="utf-8",
    )
    bag = stub_log_bag(tmp_path / "talker")
    code, out = replay_json(
        capsys, str(bag), "--mapping", str(mapping(tmp_path)), "--agent", f"{agent}:Agent",
        "--types", str(log_msg_tree(tmp_path / "msgs")),
    )  # fmt: skip
    assert code == 0, out
    assert [f["clause"] for f in out["warnings"]] == ["BAG-11"]
    assert out["transitions"] == 4


def test_bag_info_and_mapping_take_the_choice(tmp_path, capsys):
    bag = str(stub_log_bag(tmp_path / "talker"))
    assert main(["bag", "info", bag, "--json", "-"]) == 0
    plain = json.loads(capsys.readouterr().out)
    assert plain["topics"][0]["fixed_layout"] is True  # the stub: one uint8
    assert main(["bag", "info", bag, "--json", "-", "--prefer-typestore"]) == 0
    chosen = json.loads(capsys.readouterr().out)
    assert chosen["topics"][0]["fixed_layout"] is False
    assert any("BAG-11" in w for w in chosen["warnings"])
    out = tmp_path / "start.toml"
    assert (
        main(["bag", "mapping", bag, "-o", str(out), "--types", str(log_msg_tree(tmp_path / "m"))])
        == 0
    )
    text = out.read_text(encoding="utf-8")
    assert '"line"' in text
    result = replay_bag(bag, out, types=TypeChoice(prefer_typestore=True))
    assert [f.clause for f in result.findings] == ["BAG-11"]
    assert result.transitions == 4


def _pkg_msg(tmp: Path, text: str, name: str = "pkg/msg/Bad.msg") -> Path:
    msg = tmp / name
    msg.parent.mkdir(parents=True, exist_ok=True)
    msg.write_text(text, encoding="utf-8")
    return msg


BAD_TYPES = {
    "missing": lambda tmp: tmp / "missing",
    "no-msg-files": lambda tmp: tmp,
    "not-pkg-msg-name": lambda tmp: _pkg_msg(tmp, "uint8 level\n", "Log.msg"),
    "does-not-parse": lambda tmp: _pkg_msg(tmp, "uint8[ level\n"),
}


@pytest.mark.parametrize("name", sorted(BAD_TYPES))
def test_bad_types_paths_exit_2_with_one_line(tmp_path, capsys, name):
    bag = stub_log_bag(tmp_path / "talker")
    where = tmp_path / "types"
    where.mkdir()
    types = BAD_TYPES[name](where)
    code = main(["replay", str(bag), "--mapping", str(mapping(tmp_path)), "--types", str(types)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1, err
    assert err[0].startswith("marlspec replay: --types"), err


def test_bag_info_says_a_stub_defined_topic_does_not_deserialize_and_mapping_leaves_it_out(
    tmp_path, capsys
):
    # `bag mapping` on rosbag2's real sqlite3 talker bag wrote a mapping on /rosout's stub
    # `level` and said it "replays as written"; its replay was BAG-1 at the first message
    bag = str(stub_log_bag(tmp_path / "talker"))
    assert main(["bag", "info", bag, "--json", "-"]) == 0
    info = json.loads(capsys.readouterr().out)
    [warning] = [w for w in info["warnings"] if "does not deserialize" in w]
    assert warning.startswith("/rosout: its first message does not deserialize as")
    assert "--prefer-typestore" in warning
    assert warning.endswith("(BAG-1 if replayed)")
    assert info["topics"][0]["numeric_fields"] == []
    out = tmp_path / "start.toml"
    assert main(["bag", "mapping", bag, "-o", str(out)]) == 2  # nothing left to step on
    assert "no topic with a numeric field" in capsys.readouterr().err
    assert not out.exists()
    assert main(["bag", "info", bag, "--json", "-", "--prefer-typestore"]) == 0
    chosen = json.loads(capsys.readouterr().out)
    assert not any("does not deserialize" in w for w in chosen["warnings"])
