"""Bad bags fail with exactly their BAG clause; bad usage exits 2 with one line; no tracebacks.

Every BAG clause has at least one known-bad case here (a completeness test checks it), and the
good cases (an ordinary odometry bag, a recording, an mcap file whose summary tells the truth, one
type defined twice the same way) give no finding at all. The lying mcap summaries and the type
defined twice are tests/replay_mcap.py's, which tests/test_abuse_bag_summary.py tries each way.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from replay_bags import (
    COMMIT_MAPPING,
    JAZZY,
    LOG_MAPPING,
    ODOMETRY_MAPPING,
    POSE_MAPPING,
    alter_a_message,
    commit_bag,
    driver_text,
    log_msg_tree,
    mapping_file,
    mcap_records,
    record_run,
    stub_log_bag,
    write_bag,
    write_odometry,
)
from replay_mcap import (
    Mcap,
    alter_the_summary,
    chunked_poses,
    drop_an_index,
    list_a_chunk_twice,
    move_an_end_time_back,
    redefine_poses,
    rewrite_summary,
    two_definitions,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from marlspec.cli import main
from marlspec.replay import BagRecorder, TypeChoice, replay_bag
from marlspec.replay.codec import decode, encode
from marlspec.replay.msgs import RECORD_TYPE, marlspec_types, record_cdr
from marlspec.spec.clauses import CLAUSES, Family, Level

Case = Callable[[Path], tuple[Path, Path | None]]


def odometry(tmp: Path, storage: str = "mcap") -> Path:
    path = tmp / f"odom_{storage}"
    write_odometry(path, storage, seconds=1.0)
    return path


def odometry_mapping_with(tmp: Path, old: str, new: str) -> Path:
    text = ODOMETRY_MAPPING.read_text(encoding="utf-8")
    assert old in text
    return mapping_file(tmp, text.replace(old, new))


# -- BAG-1 Readable bag -------------------------------------------------------------------------


def truncated_mcap(tmp: Path) -> tuple[Path, Path | None]:
    bag = odometry(tmp)
    data = bag / f"{bag.name}.mcap"
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    return bag, ODOMETRY_MAPPING


def data_section_fails_its_crc(tmp: Path) -> tuple[Path, Path | None]:
    bag = odometry(tmp)
    alter_a_message(bag / f"{bag.name}.mcap")
    return bag, ODOMETRY_MAPPING


def corrupt_sqlite(tmp: Path) -> tuple[Path, Path | None]:
    bag = odometry(tmp, "sqlite3")
    data = bag / f"{bag.name}.db3"
    raw = bytearray(data.read_bytes())
    raw[100 : len(raw) - 100] = b"\xa5" * (len(raw) - 200)
    data.write_bytes(bytes(raw))
    return bag, ODOMETRY_MAPPING


def metadata_disagrees_on_qos(tmp: Path) -> tuple[Path, Path | None]:
    bag = odometry(tmp, "sqlite3")
    meta = bag / "metadata.yaml"
    text = meta.read_text(encoding="utf-8")
    assert "reliability: 1" in text  # version 8 writes enum numbers
    meta.write_text(text.replace("reliability: 1", "reliability: 2", 1), encoding="utf-8")
    return bag, ODOMETRY_MAPPING


def split_bag_without_metadata(tmp: Path) -> tuple[Path, Path | None]:
    bag = odometry(tmp)
    (bag / "metadata.yaml").unlink()
    return bag, ODOMETRY_MAPPING


def undecodable_message(tmp: Path) -> tuple[Path, Path | None]:
    good = JAZZY.types["geometry_msgs/msg/Pose2D"](x=1.0, y=2.0, theta=0.0)
    bag = write_bag(
        tmp / "garbage",
        [
            ("/p", "geometry_msgs/msg/Pose2D", 1, good),
            ("/p", "geometry_msgs/msg/Pose2D", 2, good),
            ("/p", "geometry_msgs/msg/Pose2D", 3, b"\x00\x01\x00\x00\x01"),
        ],
    )
    return bag, mapping_file(tmp, POSE_MAPPING)


def text_named_mcap(tmp: Path) -> tuple[Path, Path | None]:
    path = tmp / "notes.mcap"
    path.write_text("this is not an mcap file\n", encoding="utf-8")
    return path, ODOMETRY_MAPPING


def _lying_summary(tmp: Path, lie: Callable[[Mcap], None]) -> Path:
    """An mcap file of four chunks whose summary tells ``lie``, every CRC computed after it
    (they vouch for the lie: only the data section disagrees)."""
    file = chunked_poses(tmp / "bag.mcap")
    rewrite_summary(file, lie, crcs=True)
    return file


def summary_lists_a_chunk_twice(tmp: Path) -> tuple[Path, Path | None]:
    return _lying_summary(tmp, list_a_chunk_twice), mapping_file(tmp, POSE_MAPPING)


def summary_drops_a_chunk(tmp: Path) -> tuple[Path, Path | None]:
    return _lying_summary(tmp, drop_an_index), mapping_file(tmp, POSE_MAPPING)


def summary_moves_an_end_time_back(tmp: Path) -> tuple[Path, Path | None]:
    return _lying_summary(tmp, move_an_end_time_back), mapping_file(tmp, POSE_MAPPING)


def summary_redefines_a_channel(tmp: Path) -> tuple[Path, Path | None]:
    q = mapping_file(tmp, driver_text("/q", "x", "y"))
    return _lying_summary(tmp, redefine_poses), q


def summary_fails_its_crc(tmp: Path) -> tuple[Path, Path | None]:
    file = chunked_poses(tmp / "bag.mcap")
    alter_the_summary(file)
    return file, mapping_file(tmp, POSE_MAPPING)


# -- BAG-2 Mapped topics and fields exist -------------------------------------------------------


def absent_topic(tmp: Path) -> tuple[Path, Path | None]:
    return odometry(tmp), odometry_mapping_with(tmp, 'topic = "/tf"', 'topic = "/tf2"')


def topic_with_two_types(tmp: Path) -> tuple[Path, Path | None]:
    """/p recorded as Pose2D and as String (two publishers that disagree)."""
    pose, text = "geometry_msgs/msg/Pose2D", "std_msgs/msg/String"
    types = JAZZY.types
    with Writer(tmp / "two_types", version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        first = writer.add_connection("/p", pose, typestore=JAZZY)
        second = writer.add_connection("/p", text, typestore=JAZZY)
        for i in range(10):
            t = 1_700_000_000_000_000_000 + i * 100_000_000
            writer.write(first, t, JAZZY.serialize_cdr(types[pose](float(i), 0.0, 0.0), pose))
            writer.write(second, t + 1, JAZZY.serialize_cdr(types[text](data="a"), text))
    return tmp / "two_types", mapping_file(tmp, POSE_MAPPING)


def absent_field(tmp: Path) -> tuple[Path, Path | None]:
    return odometry(tmp), odometry_mapping_with(
        tmp, '"pose.pose.position.y"', '"pose.pose.position.why"'
    )


def non_numeric_field(tmp: Path) -> tuple[Path, Path | None]:
    return odometry(tmp), odometry_mapping_with(tmp, '"pose.pose.position.y"', '"header.frame_id"')


def message_valued_field(tmp: Path) -> tuple[Path, Path | None]:
    return odometry(tmp), odometry_mapping_with(
        tmp, '"pose.pose.position.y"', '"pose.pose.position"'
    )


def not_a_recording_under_the_namespace(tmp: Path) -> tuple[Path, Path | None]:
    return odometry(tmp), mapping_file(tmp, "[recorded]\n")


# -- BAG-3 Known message types ------------------------------------------------------------------

WIDGET = "acme_msgs/msg/Widget"


def widget_bag(
    tmp: Path, name: str, msgdef: str, storage: str = "mcap"
) -> tuple[Path, Path | None]:
    """Three ``/widget`` messages of a type only ``msgdef`` defines, and a mapping reading
    their ``size``."""
    bag = write_bag(
        tmp / name,
        [("/widget", WIDGET, t, b"\x00\x01\x00\x00" + bytes(8)) for t in (1, 2, 3)],
        storage=storage,
        msgdefs={"/widget": (msgdef, "RIHS01_" + "0" * 64)},
    )
    text = "[step]\nrule='driver'\ntopic='/widget'\n[agents.w]\n[[agents.w.observation]]\n"
    return bag, mapping_file(tmp, text + "topic='/widget'\nfields=['size']\n")


def one_type_two_definitions(tmp: Path) -> tuple[Path, Path | None]:
    file = two_definitions(tmp / "twice", "float32 data\nfloat32 extra\n")
    return file, mapping_file(tmp, driver_text("/x", "data"))


def undefined_type(tmp: Path) -> tuple[Path, Path | None]:
    return widget_bag(tmp, "widgets", "", storage="sqlite3")


def definition_with_an_undefined_field_type(tmp: Path) -> tuple[Path, Path | None]:
    return widget_bag(tmp, "bad_definition", "float64 size\nGadget part\n")


# -- BAG-4 At least one step --------------------------------------------------------------------


def unparsable_definition(tmp: Path) -> tuple[Path, Path | None]:
    return widget_bag(tmp, "unparsable", "float64[ size\n")


def empty_bag(tmp: Path) -> tuple[Path, Path | None]:
    bag = write_bag(
        tmp / "empty",
        [],
        topics=[("/odom", "nav_msgs/msg/Odometry"), ("/tf", "tf2_msgs/msg/TFMessage")],
    )
    return bag, ODOMETRY_MAPPING


def where_never_matches(tmp: Path) -> tuple[Path, Path | None]:
    return odometry(tmp), odometry_mapping_with(tmp, '= "base_footprint"', '= "base_link"')


def one_boundary_only(tmp: Path) -> tuple[Path, Path | None]:
    pose = JAZZY.types["geometry_msgs/msg/Pose2D"](x=1.0, y=2.0, theta=0.0)
    bag = write_bag(tmp / "one", [("/p", "geometry_msgs/msg/Pose2D", 5, pose)])
    return bag, mapping_file(tmp, POSE_MAPPING)


# -- BAG-5, BAG-6 commits -----------------------------------------------------------------------


def repeated_commit(tmp: Path) -> tuple[Path, Path | None]:
    return commit_bag(tmp / "repeat", [0, 1, 2, 2, 3, 4]), mapping_file(tmp, COMMIT_MAPPING)


def commit_gap(tmp: Path) -> tuple[Path, Path | None]:
    return commit_bag(tmp / "gap", [0, 1, 2, 4, 5, 6]), mapping_file(tmp, COMMIT_MAPPING)


# -- BAG-7 Recorded digests reproduce -----------------------------------------------------------


def tampered_recording(tmp: Path) -> tuple[Path, Path | None]:
    original = tmp / "run"
    record_run(original, episodes=2)
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(marlspec_types())
    tampered = tmp / "tampered"
    with (
        Reader(original) as reader,
        Writer(tampered, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        out = {
            c.topic: writer.add_connection(c.topic, c.msgtype, typestore=store)
            for c in reader.connections
        }
        for connection, stamp, raw in reader.messages():
            data = raw
            if connection.topic == "/marlspec/step":
                record = store.deserialize_cdr(raw, RECORD_TYPE)
                if (record.episode, record.step) == (1, 2):
                    value = decode(bytes(record.payload))
                    value["rewards"] = {a: r + 1.0 for a, r in value["rewards"].items()}
                    data = record_cdr("step", 1, 2, encode(value))
            writer.write(out[connection.topic], stamp, data)
    return tampered, None


def _recording_without(
    tmp: Path, name: str, drop: Callable[[list[tuple[int, int]]], list[int]]
) -> tuple[Path, Path | None]:
    """A recording copied message by message, leaving out the checkpoints ``drop`` picks from
    their ``(message index, transitions)`` list, in order."""
    original = tmp / "run"
    record_run(original, episodes=3)
    tampered = tmp / name
    with (
        Reader(original) as reader,
        Writer(tampered, version=9, storage_plugin=StoragePlugin.MCAP) as writer,
    ):
        out = {
            c.topic: writer.add_connection(
                c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest
            )
            for c in reader.connections
        }
        messages = list(reader.messages())
        store = get_typestore(Stores.ROS2_JAZZY)
        store.register(marlspec_types())
        checkpoints = [
            (i, decode(bytes(store.deserialize_cdr(raw, RECORD_TYPE).payload))["steps"])
            for i, (c, _, raw) in enumerate(messages)
            if c.topic.endswith("/checkpoint")
        ]
        dropped = set(drop(checkpoints))
        for index, (connection, stamp, raw) in enumerate(messages):
            if index not in dropped:
                writer.write(out[connection.topic], stamp, raw)
    return tampered, None


def recording_without_checkpoints(tmp: Path) -> tuple[Path, Path | None]:
    # replayed with no finding: nothing was left to check its transitions against
    return _recording_without(tmp, "no-checkpoints", lambda found: [i for i, _ in found])


def recording_without_its_last_checkpoint(tmp: Path) -> tuple[Path, Path | None]:
    # the transitions after the last checkpoint left were never checked (the run's end writes
    # two with the same count: a chunk at on_flush, another at on_train_end)
    def last(found: list[tuple[int, int]]) -> list[int]:
        final = max(steps for _, steps in found)
        return [i for i, steps in found if steps == final]

    return _recording_without(tmp, "no-last-checkpoint", last)


# -- BAG-8 Complete recording -------------------------------------------------------------------


class NeverEnds(BagRecorder):
    """A recorder that never sees the run end (what a killed process leaves)."""

    def on_train_end(self, data: object) -> None:
        return None


def cut_mcap_with_intact_chunks(tmp: Path) -> tuple[Path, Path | None]:
    bag = tmp / "long"
    write_odometry(bag, "mcap", seconds=100.0)
    data = bag / "long.mcap"
    second = [pos for op, pos, _ in mcap_records(data.read_bytes()) if op == 0x06][1]
    data.write_bytes(data.read_bytes()[: second + 100])
    return bag, ODOMETRY_MAPPING


def cut_recording(tmp: Path) -> tuple[Path, Path | None]:
    from marlspec import RandomAgent, Trainer
    from marlspec.envs.rendezvous import RendezvousEnv

    bag = tmp / "cut"
    Trainer(RendezvousEnv(max_cycles=20), RandomAgent(0), [NeverEnds(bag)]).run(2, seed=0)
    return bag, None


# -- BAG-11 Bag definitions agree with the chosen ones -------------------------------------------


def stub_definition_typestore_preferred(tmp: Path) -> tuple[Path, Path | None]:
    return stub_log_bag(tmp / "talker"), mapping_file(tmp, LOG_MAPPING)


def stub_definition_msg_files_given(tmp: Path) -> tuple[Path, Path | None]:
    log_msg_tree(tmp / "msgs")
    return stub_log_bag(tmp / "talker"), mapping_file(tmp, LOG_MAPPING)


TYPES: dict[Case, Callable[[Path], TypeChoice]] = {
    stub_definition_typestore_preferred: lambda tmp: TypeChoice(prefer_typestore=True),
    stub_definition_msg_files_given: lambda tmp: TypeChoice((tmp / "msgs",)),
}
"""The definitions a case's replay prefers (``--types``, ``--prefer-typestore``)."""


def type_args(choice: TypeChoice | None) -> list[str]:
    if choice is None:
        return []
    args = [a for p in choice.files for a in ("--types", str(p))]
    return args + (["--prefer-typestore"] if choice.prefer_typestore else [])


BAD: dict[str, list[Case]] = {
    "BAG-1": [
        truncated_mcap,
        data_section_fails_its_crc,
        corrupt_sqlite,
        undecodable_message,
        text_named_mcap,
        summary_lists_a_chunk_twice,
        summary_drops_a_chunk,
        summary_moves_an_end_time_back,
        summary_redefines_a_channel,
        summary_fails_its_crc,
    ],
    "BAG-2": [
        absent_topic,
        topic_with_two_types,
        absent_field,
        non_numeric_field,
        message_valued_field,
        not_a_recording_under_the_namespace,
    ],
    "BAG-3": [
        undefined_type,
        definition_with_an_undefined_field_type,
        unparsable_definition,
        one_type_two_definitions,
    ],
    "BAG-4": [empty_bag, where_never_matches, one_boundary_only],
    "BAG-5": [repeated_commit],
    "BAG-6": [commit_gap],
    "BAG-7": [
        tampered_recording,
        recording_without_checkpoints,
        recording_without_its_last_checkpoint,
    ],
    "BAG-8": [cut_recording, cut_mcap_with_intact_chunks],
    "BAG-10": [metadata_disagrees_on_qos, split_bag_without_metadata],
    "BAG-11": [stub_definition_typestore_preferred, stub_definition_msg_files_given],
}

CASES = [
    pytest.param(clause_id, case, id=f"{clause_id}-{case.__name__}")
    for clause_id, cases in BAD.items()
    for case in cases
]


NOT_BREAKABLE_BY_A_BAG = {
    "BAG-9": "the replay order is imposed by the reader; tests/test_replay_order.py checks it",
}


def test_every_bag_clause_has_a_known_bad_case():
    bag_clauses = {c for c in CLAUSES if CLAUSES[c].family is Family.BAG}
    assert sorted(BAD) == sorted(bag_clauses - set(NOT_BREAKABLE_BY_A_BAG))


@pytest.mark.parametrize(("clause_id", "case"), CASES)
def test_a_known_bad_bag_fails_with_exactly_its_clause(tmp_path, clause_id, case):
    bag, mapping = case(tmp_path)
    types = TYPES[case](tmp_path) if case in TYPES else None
    result = replay_bag(bag, mapping, types=types)
    assert {f.clause for f in result.findings} == {clause_id}, [str(f) for f in result.findings]
    assert result.report().passed is (CLAUSES[clause_id].level is Level.SHOULD)


@pytest.mark.parametrize(("clause_id", "case"), CASES)
def test_the_cli_reports_a_bad_bag_with_its_clause_and_exit_code(tmp_path, capsys, clause_id, case):
    bag, mapping = case(tmp_path)
    argv = ["replay", str(bag), "--json", "-"]
    argv += type_args(TYPES[case](tmp_path) if case in TYPES else None)
    if mapping is not None:
        argv += ["--mapping", str(mapping)]
    code = main(argv)
    out = json.loads(capsys.readouterr().out)
    must = CLAUSES[clause_id].level is Level.MUST
    assert code == (1 if must else 0)
    listed = out["violations"] if must else out["warnings"]
    assert [f["clause"] for f in listed][:1] == [clause_id]
    # a warning's check passes (marked "(warning)"): the verdict, JUnit and exit code agree
    status = "fail" if must else "pass"
    assert {c["status"] for c in out["checks"] if c["name"] == clause_id} == {status}


def test_good_bags_give_no_finding(tmp_path):
    assert replay_bag(odometry(tmp_path), ODOMETRY_MAPPING).findings == ()
    record_run(tmp_path / "run", episodes=1)
    assert replay_bag(tmp_path / "run").findings == ()
    good_commits = commit_bag(tmp_path / "commits", range(6))
    assert replay_bag(good_commits, mapping_file(tmp_path, COMMIT_MAPPING)).findings == ()
    honest_summary = chunked_poses(tmp_path / "chunks.mcap")
    rewrite_summary(honest_summary, None, crcs=True)
    assert replay_bag(honest_summary, mapping_file(tmp_path, POSE_MAPPING)).findings == ()
    same_twice = two_definitions(tmp_path / "same", "float64 data\n")
    x = mapping_file(tmp_path, driver_text("/x", "data"))
    assert replay_bag(same_twice, x).findings == ()


# -- usage and load errors: exit 2, one line ----------------------------------------------------


def not_a_bag_file(tmp: Path) -> list[str]:
    path = tmp / "notes.txt"
    path.write_text("hello\n", encoding="utf-8")
    return [str(path), "--mapping", str(ODOMETRY_MAPPING)]


def directory_without_metadata(tmp: Path) -> list[str]:
    (tmp / "dir").mkdir()
    return [str(tmp / "dir"), "--mapping", str(ODOMETRY_MAPPING)]


def missing_bag(tmp: Path) -> list[str]:
    return [str(tmp / "nowhere"), "--mapping", str(ODOMETRY_MAPPING)]


def missing_mapping(tmp: Path) -> list[str]:
    return [str(odometry(tmp)), "--mapping", str(tmp / "nowhere.toml")]


def invalid_mapping(tmp: Path) -> list[str]:
    return [str(odometry(tmp)), "--mapping", str(mapping_file(tmp, "[step]\nrule = 3\n"))]


def no_mapping_for_an_ordinary_bag(tmp: Path) -> list[str]:
    return [str(odometry(tmp))]


def missing_agent(tmp: Path) -> list[str]:
    return [str(odometry(tmp)), "--mapping", str(ODOMETRY_MAPPING), "--agent", "no_such_mod:Agent"]


def agent_without_get_action(tmp: Path) -> list[str]:
    return [str(odometry(tmp)), "--mapping", str(ODOMETRY_MAPPING), "--agent", "math:pi"]


USAGE = [
    not_a_bag_file,
    directory_without_metadata,
    missing_bag,
    missing_mapping,
    invalid_mapping,
    no_mapping_for_an_ordinary_bag,
    missing_agent,
    agent_without_get_action,
]


@pytest.mark.parametrize(
    ("link_to", "why"),
    [("loop", "too many levels of symbolic links"), ("gone", "a link to 'gone', which does not")],
)
@pytest.mark.parametrize("where", ["bag", "--types"])
def test_a_link_that_leads_nowhere_says_why_not_no_such_file(tmp_path, capsys, link_to, why, where):
    link = tmp_path / "loop"
    link.symlink_to(link_to)  # "loop" -> "loop": a loop; "loop" -> "gone": a dangling link
    args = [str(link)] if where == "bag" else [str(odometry(tmp_path)), "--types", str(link)]
    assert main(["replay", *args, "--mapping", str(ODOMETRY_MAPPING)]) == 2
    err = capsys.readouterr().err
    assert why in err, err
    assert "no such file" not in err


@pytest.mark.parametrize("case", USAGE, ids=[c.__name__ for c in USAGE])
def test_a_usage_or_load_error_exits_2_with_one_line(tmp_path, capsys, case):
    code = main(["replay", *case(tmp_path)])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("marlspec replay: ")


def run_cli(*args: str, code: str | None = None) -> subprocess.CompletedProcess[str]:
    prefix = [sys.executable, "-c", code] if code else [sys.executable, "-m", "marlspec"]
    return subprocess.run(
        [*prefix, "replay", *args], capture_output=True, text=True, timeout=60, check=False
    )


def test_a_real_process_prints_no_traceback_for_a_corrupt_bag(tmp_path):
    bag, mapping = truncated_mcap(tmp_path)
    corrupt = run_cli(str(bag), "--mapping", str(mapping))
    assert corrupt.returncode == 1
    assert "BAG-1" in corrupt.stderr
    assert "Traceback" not in corrupt.stderr


def test_without_rosbags_the_command_says_how_to_install_it(tmp_path):
    code = (
        "import contextlib, sys\n"
        "sys.modules['rosbags'] = None\n"
        "from marlspec.cli import main\n"
        "rc = main(sys.argv[1:])\n"
        "with contextlib.suppress(SystemExit):\n"
        "    main(['replay', '--help'])\n"
        "sys.exit(rc)\n"
    )
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("{}\n", encoding="utf-8")
    result = run_cli(str(bag), "--mapping", str(ODOMETRY_MAPPING), code=code)
    assert result.returncode == 2
    assert result.stderr.strip() == (
        "marlspec replay: rosbags is not installed: install marlspec[bag] "
        "(pip install 'marlspec[bag]')"
    )
    assert "--mapping" in result.stdout  # marlspec replay --help works without rosbags


def test_a_bag_copied_without_its_data_file_is_a_bag_1_finding(tmp_path):
    bag = odometry(tmp_path)
    moved = tmp_path / "moved"
    shutil.copytree(bag, moved)
    (moved / f"{bag.name}.mcap").unlink()
    result = replay_bag(moved, ODOMETRY_MAPPING)
    assert [f.clause for f in result.findings] == ["BAG-1"]
