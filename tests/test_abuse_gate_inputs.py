"""Inputs of a CI gate written by other tools or by hand: a trace opening with a byte order mark
(Windows tools write one) is read, not refused with "not valid JSON at column 1"; an option a
fixture does not take fails the test in one line, not with a TypeError traceback."""

from __future__ import annotations

import textwrap
from pathlib import Path

from cli_run import marlspec, python

ROOT = Path(__file__).resolve().parent.parent
TRACE = ROOT / "conformance" / "traces" / "pass-episode-exception.jsonl"
ENVS = ROOT / "conformance" / "envs"


def test_a_trace_with_a_byte_order_mark_is_checked(tmp_path: Path):
    marked = tmp_path / "bom.jsonl"
    marked.write_bytes(b"\xef\xbb\xbf" + TRACE.read_bytes())
    out = marlspec("check-trace", str(marked), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    plain = marlspec("check-trace", str(TRACE), cwd=tmp_path)
    assert plain.returncode == 0, plain.stderr


def test_a_byte_order_mark_past_the_first_line_is_still_an_error(tmp_path: Path):
    lines = TRACE.read_bytes().splitlines(keepends=True)
    broken = tmp_path / "late-bom.jsonl"
    broken.write_bytes(lines[0] + b"\xef\xbb\xbf" + b"".join(lines[1:]))
    out = marlspec("check-trace", str(broken), cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "line 2" in out.stderr


GATE = f"""
import sys

sys.path.insert(0, {str(ENVS)!r})


def test_env_with_an_agent_option(marlspec_check_env):
    marlspec_check_env("reference:ReferenceEnv", episodes=3)


def test_agent_with_a_typo(marlspec_check_agent):
    marlspec_check_agent("marlspec.agents:random_agent", timout=5)


def test_env_with_no_such_profile(marlspec_check_env):
    marlspec_check_env("reference:ReferenceEnv", profile="ful")
"""


def test_an_option_a_fixture_does_not_take_or_a_profile_it_lacks_fails_in_one_line(tmp_path: Path):
    (tmp_path / "test_gate.py").write_text(textwrap.dedent(GATE), encoding="utf-8")
    out = python("-m", "pytest", "-q", "-p", "no:cacheprovider", "test_gate.py", cwd=tmp_path)
    assert out.returncode == 1, out.stdout[-3000:]
    assert "3 failed" in out.stdout
    assert out.stdout.count("does not take these options") >= 2, out.stdout[-3000:]
    assert "no profile 'ful': choose one of" in out.stdout
    assert "Traceback" not in out.stdout
    assert "site-packages" not in out.stdout
    assert "src/marlspec" not in out.stdout


ODD_GATE = f"""
import sys

sys.path.insert(0, {str(ENVS)!r})

from marlspec.conformance import Profile


def test_no_episodes(marlspec_check_env):
    marlspec_check_env(
        "mutants:NanReward",
        profile=Profile(examples=8, episodes=0, max_steps=300, drawn_steps=24, det_episodes=2),
    )


def test_no_steps(marlspec_check_env):
    marlspec_check_env(
        "mutants:NanReward",
        profile=Profile(examples=1, episodes=1, max_steps=0, drawn_steps=0, det_episodes=1),
    )


def test_no_profile(marlspec_check_env):
    marlspec_check_env("mutants:NanReward", profile=None)


def test_strict_no(marlspec_check_env):
    marlspec_check_env("reference:ReferenceEnv", strict="no")
"""


def test_a_profile_that_looks_at_nothing_fails_the_gate_in_one_line(tmp_path: Path):
    # episodes=0 passed NanReward (every run empty, seven clauses "not exercised"): a green
    # gate; max_steps=0 and profile=None failed with a traceback, strict="no" was strict
    (tmp_path / "test_odd.py").write_text(textwrap.dedent(ODD_GATE), encoding="utf-8")
    out = python("-m", "pytest", "-q", "-p", "no:cacheprovider", "test_odd.py", cwd=tmp_path)
    assert "4 failed" in out.stdout, out.stdout[-3000:]
    assert "profile.episodes must be an integer of at least 1, got 0" in out.stdout
    assert "profile.max_steps must be an integer of at least 1, got 0" in out.stdout
    assert "profile must be 'quick', 'full' or a Profile, got None" in out.stdout
    assert "strict must be True or False, got 'no'" in out.stdout
    assert "Traceback" not in out.stdout


def test_replaying_an_empty_list_of_reproducers_is_a_usage_error(tmp_path: Path):
    # it passed any target, a missing module included: nothing replayed, nothing failed
    (tmp_path / "none.json").write_text("[]", encoding="utf-8")
    out = marlspec("check", "nosuch_module:Env", "--replay-repro", "none.json", cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert "holds no reproducers" in out.stderr
