"""The relay's fault schedule: keyed decisions (replayable whatever the timing), TOML, errors."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from marlspec.ros.schedule import (
    Burst,
    FaultRule,
    FaultSchedule,
    RelayConfig,
    Stall,
    load_schedule,
    schedule_from_mapping,
)

ROOT = Path(__file__).resolve().parents[1]
SCHEDULE = FaultSchedule(
    seed=11,
    rule=(
        FaultRule(
            topic="/robot_*/odom",
            drop=0.1,
            burst=Burst(good_to_bad=0.1, bad_to_good=0.4),
            delay=0.01,
            jitter=0.02,
            duplicate=0.2,
            reorder=0.1,
            reorder_window=3,
            stall=Stall(at=30, duration=0.5),
            backwards=0.05,
        ),
    ),
)


def _decisions(topic: str, interleave: int) -> list[object]:
    """Topic ``topic``'s first 200 decisions, with another topic's traffic in between."""
    ours, other = SCHEDULE.faults(topic), SCHEDULE.faults("/robot_1/odom")
    chance = random.Random(interleave)
    found = []
    while len(found) < 200:
        for _ in range(chance.randrange(4)):
            other.next()
        found.append(ours.next())
    return found


def test_a_topic_s_decisions_replay_whatever_the_other_topics_carry():
    first = _decisions("/robot_0/odom", interleave=1)
    assert first == _decisions("/robot_0/odom", interleave=2)
    kinds = {(d.drop, d.copies > 1, d.hold > 0, d.backwards > 0) for d in first}  # type: ignore[attr-defined]
    assert {
        (True, False, False, False),
        (False, True, False, False),
        (False, False, True, False),
        (False, False, False, True),
    } <= kinds


def test_decisions_are_the_same_in_another_process():
    code = (
        "from marlspec.ros.schedule import FaultSchedule, FaultRule\n"
        "f = FaultSchedule(seed=3, rule=(FaultRule(drop=0.5, jitter=0.1),)).faults('/a')\n"
        "print([(d.drop, round(d.delay, 9)) for d in (f.next() for _ in range(50))])\n"
    )
    runs = {
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout
        for _ in range(2)
    }
    here = FaultSchedule(seed=3, rule=(FaultRule(drop=0.5, jitter=0.1),)).faults("/a")
    assert runs == {f"{[(d.drop, round(d.delay, 9)) for d in (here.next() for _ in range(50))]}\n"}


def test_seeds_and_topics_change_the_decisions():
    def drops(seed: int, topic: str) -> list[bool]:
        f = FaultSchedule(seed=seed, rule=(FaultRule(drop=0.5),)).faults(topic)
        return [f.next().drop for _ in range(64)]

    assert drops(1, "/a") != drops(2, "/a")
    assert drops(1, "/a") != drops(1, "/b")


def test_a_warm_up_a_crash_and_unmatched_topics():
    rule = FaultRule(topic="/robot_0/*", start=2, drop=1.0, crash_at=5)
    f = FaultSchedule(rule=(rule,)).faults("/robot_0/odom")
    got = [f.next() for _ in range(6)]
    assert [d.drop for d in got[:5]] == [False, False, True, True, True]
    assert got[5].crash
    passing = FaultSchedule(rule=(rule,)).faults("/robot_1/odom")
    assert not any(passing.next().drop for _ in range(10))


def test_windows_from_the_first_command_count_from_open_windows_only():
    rule = FaultRule(drop=0.5, stall=Stall(at=2, duration=1.0), crash_at=4)
    late = FaultSchedule(seed=3, rule=(rule,), windows_from="command").faults("/a")
    plain = FaultSchedule(seed=3, rule=(FaultRule(drop=0.5),)).faults("/a")
    before = [late.next() for _ in range(6)]  # no command yet: no window, no crash
    assert [d.window for d in before] == [None] * 6
    assert not any(d.crash for d in before)
    assert all(late.stall_for(d.window) is None for d in before)
    late.open_windows()
    late.open_windows()  # a second command does not move the count
    after = [late.next() for _ in range(5)]
    assert [d.window for d in after] == [0, 1, 2, 3, 4]
    assert [late.stall_for(d.window) for d in after[:3]] == [None, None, 1.0]
    assert after[4].crash
    # the keyed decisions are the topic's own message numbers, whatever the windows
    assert [d.drop for d in before + after[:4]] == [plain.next().drop for _ in range(10)]


def test_bursts_come_in_runs():
    f = FaultSchedule(rule=(FaultRule(burst=Burst(good_to_bad=0.05, bad_to_good=0.2)),)).faults(
        "/a"
    )
    drops = [f.next().drop for _ in range(2000)]
    runs = "".join("x" if d else "." for d in drops).split(".")
    assert max(len(r) for r in runs) >= 5  # mean run 1 / 0.2 = 5 messages


def test_the_example_schedule_loads(tmp_path):
    schedule = load_schedule(ROOT / "examples" / "ros" / "faults.toml")
    assert schedule.seed == 7
    assert schedule.rule_for("/robot_0/odom") is schedule.rule[0]
    assert schedule.rule_for("/robot_2/odom") is schedule.rule[1]
    assert schedule.rule[1].burst is not None


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("seed = 1\n[[rule]]\ndrop = 1.5\n", "rule.drop"),
        ("[[rule]]\ndelay = -1\n", "rule.delay"),
        ("[[rule]]\nloss = 0.1\n", "loss"),
        ("[[rule]]\nburst = { good_to_bad = 2 }\n", "burst.good_to_bad"),
        ("seed = 'x'\n", "seed"),
        ("[[rule]]\npartition = { at = -1 }\n", "partition.at"),
        ("seed = [\n", "not TOML"),
        ("windows_from = 'reset'\n", "windows_from"),
        # each was taken: inf reached Condition.wait(inf), 1e300 a stamp in nanoseconds
        ("[[rule]]\ndelay = inf\n", "rule.delay must be a number of seconds from 0 to 1e+06"),
        ("[[rule]]\nbackwards_by = 1e300\n", "rule.backwards_by"),
        ("[[rule]]\nstall = { at = 1, duration = inf }\n", "stall.duration"),
        ("[[rule]]\npartition = { at = 1, duration = nan }\n", "partition.duration"),
        # a RecursionError: exit 3
        ("a = " + "[" * 600 + "\n", "nested too deeply"),
        ("# " + "x" * (1 << 20) + "\n", "larger than 1048576 bytes"),
    ],
)
def test_a_bad_schedule_is_a_one_line_usage_error(tmp_path, text, named):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "marlspec", "faults", "--forward", "/a", "--schedule", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert named in lines[0]


def test_relay_names_are_checked():
    with pytest.raises(ValueError, match="absolute"):
        RelayConfig(forward=("robot_0/odom",))
    with pytest.raises(ValueError, match="nothing to relay"):
        RelayConfig()
    assert RelayConfig(forward=("/robot_0/odom",)).relayed("/robot_0/odom") == "/relay/robot_0/odom"


def test_the_docs_show_the_example_schedule():
    page = (ROOT / "docs" / "ros2.md").read_text(encoding="utf-8")
    block = page.split("`examples/ros/faults.toml`:\n\n```toml\n", 1)[1].split("```", 1)[0]
    shown = schedule_from_mapping(tomllib.loads(block))
    assert shown == load_schedule(ROOT / "examples" / "ros" / "faults.toml")


def test_what_a_running_relay_said_is_read_without_moving_its_output_offset():
    # FaultRelay.said() is read after every step call of a faulty episode (the count that
    # decides whether a cell was exercised), while the relay writes through the same file
    # offset: a seek would make its next line land in the middle of the file
    import json as _json
    import tempfile

    from marlspec.ros.faults import CRASH_NOTE, STATS_PREFIX, FaultRelay

    relay = FaultRelay(RelayConfig(forward=("/robot_0/odom",)), domain_id=0)
    with tempfile.TemporaryFile(buffering=0) as out:  # as the child writes: unbuffered
        relay._stderr = out  # what a started relay writes to (no process in this test)
        assert relay.said() is None  # nothing said yet
        out.write(b"marlspec-faults ready\n")
        out.write((STATS_PREFIX + _json.dumps({"/robot_0/odom": {"in": 9, "held": 2}})).encode())
        out.write(b"\n")
        assert relay.said() == 2
        position = out.tell()
        out.write((STATS_PREFIX + '{"/robot_0/odom": {"held": 7').encode())  # half written
        assert relay.said() == 2  # the last complete line
        assert out.tell() == position + len(STATS_PREFIX) + 28  # the offset never moved
        out.write(b', "dropped": 1}}\n')
        assert relay.said() == 8
        out.write(f"{CRASH_NOTE} 40\n".encode())
        assert relay.said() == 1  # a crash counts one
    relay._stderr = None


@pytest.mark.parametrize("device", ["/dev/zero", "fifo"])
def test_a_schedule_that_is_no_regular_file_is_refused_at_once(tmp_path, device):
    # /dev/zero was read whole (2.6 GB in 4 s, then MemoryError: exit 3); a FIFO blocked
    if device == "fifo":
        device = str(tmp_path / "fifo")
        os.mkfifo(device)
    done = subprocess.run(
        [sys.executable, "-m", "marlspec", "faults", "--forward", "/a", "--schedule", device],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 2, done.stderr
    assert "not a regular file" in done.stderr


def test_a_plan_too_large_for_the_checking_child_is_one_line_naming_the_rules(tmp_path):
    # past 128 KiB the child did not start: a LoadError naming "<bound method EnvHost.make ...>"
    from marlspec.conformance.faults import check_faults
    from marlspec.errors import LoadError

    rules = "".join(f'[[rule]]\ntopic = "/robot_{i}/odom"\ndelay = 0.01\n' for i in range(3000))
    (tmp_path / "big.toml").write_text(f"seed = 1\n{rules}", encoding="utf-8")
    with pytest.raises(LoadError, match=r"the fault plan \(3000 rules\) is \d+ bytes, more than"):
        check_faults("marlspec.ros:demo_env", str(tmp_path / "big.toml"))
