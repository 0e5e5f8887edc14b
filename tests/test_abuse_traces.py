"""check-trace cannot be fooled or flooded.

A clause the checker stopped checking after an order break is ``skip`` (not checked), never
``pass``; hostile lines (endless, deeply nested, huge integers) are load errors naming their line
(exit 2); a huge trace with one repeated bug is checked in bounded memory into one grouped
finding, and its JSON, JUnit and table stay small.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import mutated_traces

from marlspec.cli import main
from marlspec.conformance.traces import EV_CLAUSES, check_trace, check_trace_events
from marlspec.contracts.events import Event
from marlspec.errors import TraceFormatError
from marlspec.traces.format import MAX_LINE_BYTES, dumps_record, event_line

START = dumps_record("on_train_start", None, None)


def statuses(report_json: dict[str, object]) -> dict[str, str]:
    return {c["name"]: c["status"] for c in report_json["checks"]}  # type: ignore[attr-defined]


# -- not checked is not passed ----------------------------------------------------------------


def test_a_one_line_bogus_trace_passes_no_clause(tmp_path: Path) -> None:
    path = tmp_path / "bogus.jsonl"
    path.write_text(dumps_record("bogus", None, None) + "\n")
    report = check_trace(path)
    got = statuses(report.to_json())
    assert got["EV-1"] == "fail"
    assert "pass" not in got.values()
    assert {got[c] for c in EV_CLAUSES if c != "EV-1"} == {"skip"}


def test_clauses_after_a_grammar_break_are_not_checked() -> None:
    events = [("on_train_start", None, None), ("on_train_start", None, None)]
    got = statuses(check_trace_events(events).to_json())
    assert got == {c: "fail" if c == "EV-2" else "skip" for c in EV_CLAUSES}


def test_an_empty_trace_passes_no_clause(tmp_path: Path) -> None:
    path = tmp_path / "empty.jsonl"
    path.write_text("")
    got = statuses(check_trace(path).to_json())
    assert got["EV-3"] == "fail"
    assert "pass" not in got.values()


def test_a_run_cut_short_was_checked_to_its_end() -> None:
    got = statuses(check_trace_events([("on_train_start", None, None)]).to_json())
    assert got == {c: "fail" if c == "EV-3" else "pass" for c in EV_CLAUSES}


@settings(max_examples=100)
@given(mutated_traces())
def test_no_clause_passes_once_the_order_is_broken(
    events: list[tuple[str, int | None, int | None]],
) -> None:
    report = check_trace_events(events)
    broke = any(f.clause in {"EV-1", "EV-2"} for f in report.findings)
    if broke:
        assert "pass" not in statuses(report.to_json()).values()


# -- hostile lines are load errors with their line number -------------------------------------


def _trace_with(tmp_path: Path, bad: bytes, *, newline: bool = True) -> Path:
    path = tmp_path / "hostile.jsonl"
    path.write_bytes(START.encode() + b"\n" + bad + (b"\n" if newline else b""))
    return path


HOSTILE = {
    "deep-nesting": b"[" * 100_000,
    "deep-nesting-in-an-object": b'{"event": "on_reset", "x": ' + b"[" * 100_000,
    "5000-digit-integer": b'{"event": "on_train_end", "episode": '
    + b"9" * 5000
    + b', "step": null}',
    "line-over-the-bound": b'{"event": "on_train_end", "pad": "' + b"x" * MAX_LINE_BYTES + b'"}',
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_a_hostile_line_is_a_load_error_naming_its_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str
) -> None:
    path = _trace_with(tmp_path, HOSTILE[name])
    assert main(["check-trace", str(path), "--json", "-"]) == 2
    out = capsys.readouterr()
    assert out.out == ""
    assert len(out.err.strip().splitlines()) == 1, out.err
    assert "line 2:" in out.err
    assert "Traceback" not in out.err


def test_a_line_without_end_is_refused_at_the_bound(tmp_path: Path) -> None:
    path = _trace_with(tmp_path, b"x" * (3 * MAX_LINE_BYTES), newline=False)
    with pytest.raises(TraceFormatError) as err:
        check_trace(path)
    assert err.value.line == 2


def test_a_text_stream_with_an_endless_line_is_refused() -> None:
    with pytest.raises(TraceFormatError) as err:
        check_trace(io.StringIO(START + "\n" + "[" * (2 * MAX_LINE_BYTES)))
    assert err.value.line == 2


@pytest.mark.timeout(30)
def test_dev_zero_is_a_load_error_not_a_hang(capsys: pytest.CaptureFixture[str]) -> None:
    if not Path("/dev/zero").exists():
        pytest.skip("no /dev/zero here")
    assert main(["check-trace", "/dev/zero"]) == 2
    assert "line 1:" in capsys.readouterr().err


def test_a_line_at_the_bound_is_still_read(tmp_path: Path) -> None:
    record = dumps_record("on_train_end", None, None)
    prefix = record[:-1] + ', "pad": "'
    padded = prefix + "x" * (MAX_LINE_BYTES - len(prefix) - 2) + '"}'
    assert len(padded) == MAX_LINE_BYTES
    path = _trace_with(tmp_path, padded.encode())
    assert check_trace(path).verdict == "pass"


# -- a huge trace with one repeated bug -------------------------------------------------------

MEASURE = """
import sys
from pathlib import Path
from marlspec.cli import main
code = main(sys.argv[1:])
hwm = [l for l in Path("/proc/self/status").read_text().splitlines() if l.startswith("VmHWM:")]
print(code, hwm[0].split()[1])
"""
"""Peak RSS from ``VmHWM`` (this process image only): ``ru_maxrss`` also counts the parent's
memory at the fork before ``exec``, so under a big pytest process it read 375 MB for a 48 MB run."""


def write_repeated_bug(path: Path, steps: int) -> None:
    """One episode whose every ``after_step`` carries the next step's index (EV-5 each step)."""
    with path.open("w", encoding="utf-8") as out:
        out.write(START + "\n")
        out.write(dumps_record("on_episode_start", 0, None) + "\n")
        out.write(dumps_record("on_reset", 0, None) + "\n")
        for k in range(steps):
            out.write(f'{{"event":"before_step","episode":0,"step":{k}}}\n')
            out.write(f'{{"event":"after_step","episode":0,"step":{k + 1}}}\n')
        out.write(dumps_record("on_episode_end", 0, None) + "\n")
        out.write(dumps_record("on_flush", 0, None) + "\n")
        out.write(dumps_record("on_train_end", None, None) + "\n")


@pytest.mark.timeout(120)
def test_a_huge_trace_with_one_repeated_bug_is_one_grouped_finding(tmp_path: Path) -> None:
    steps = 200_000
    trace = tmp_path / "big.jsonl"
    write_repeated_bug(trace, steps)
    assert trace.stat().st_size > 19_000_000
    report, junit = tmp_path / "report.json", tmp_path / "junit.xml"
    argv = ["check-trace", str(trace), "--json", str(report), "--junit", str(junit)]
    result = subprocess.run(  # without --json -, the table goes to stderr: it must finish too
        [sys.executable, "-c", MEASURE, *argv],
        capture_output=True,
        text=True,
        timeout=110,
        check=False,
    )
    code, max_rss_kib = (int(x) for x in result.stdout.split())
    assert code == 1, result.stderr
    assert report.stat().st_size < 20_000
    assert junit.stat().st_size < 20_000
    assert len(result.stderr) < 20_000
    data = json.loads(report.read_text("utf-8"))
    (violation,) = data["violations"]
    assert (violation["clause"], violation["count"]) == ("EV-5", steps)
    assert violation["first"]["line"] == 5
    assert violation["last"]["line"] == 3 + 2 * steps
    assert 1 <= len(violation["examples"]) <= 5
    assert [f.attrib["type"] for f in ET.parse(junit).iter("failure")] == ["EV-5"]
    assert max_rss_kib < 200_000, f"{max_rss_kib} KiB for a {trace.stat().st_size} B trace"


@settings(max_examples=200, deadline=None)
@given(
    st.one_of(
        st.sampled_from([e.value for e in Event]),
        st.text(max_size=12),
    ),
    st.one_of(st.none(), st.integers(), st.booleans()),
    st.one_of(st.none(), st.integers(), st.booleans()),
)
def test_the_fast_event_line_is_the_json_line_character_for_character(event, episode, step):
    # digests (EventDigest, recordings) hash these lines: the fast path must never differ
    assert event_line(event, episode, step) == dumps_record(event, episode, step)
