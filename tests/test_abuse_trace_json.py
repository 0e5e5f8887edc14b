"""Trace lines that Python's ``json`` reads but that are not one plain JSON object: a key given
twice (the last value hides the first) and ``NaN``/``Infinity`` (not JSON). Both are format
errors, exit 2, naming the line; the same trace written plainly passes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from marlspec.cli import main
from marlspec.errors import TraceFormatError
from marlspec.traces import parse_line


def line(event: str, episode: int | None = None, step: int | None = None) -> str:
    return json.dumps({"event": event, "episode": episode, "step": step})


def trace(tmp: Path, middle: list[str]) -> Path:
    lines = [line("on_train_start"), line("on_episode_start", 0), line("on_reset", 0)]
    lines += middle
    lines += [line("on_episode_end", 0), line("on_flush", 0), line("on_train_end")]
    path = tmp / "trace.jsonl"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


HONEST = [line("before_step", 0, 0), line("after_step", 0, 0)]

HOSTILE = {
    "event-twice": ('{"event":"bogus","event":"before_step","episode":0,"step":0}', "event"),
    "step-twice": ('{"event":"before_step","episode":0,"step":7,"step":0}', "step"),
    "nested-key-twice": (
        '{"event":"before_step","episode":0,"step":0,"extra":{"a":1,"a":2}}',
        "a",
    ),
    "nan": ('{"event":"before_step","episode":0,"step":0,"x":NaN}', "NaN"),
    "infinity": ('{"event":"before_step","episode":0,"step":0,"x":Infinity}', "Infinity"),
    "minus-infinity": ('{"event":"before_step","episode":0,"step":0,"x":-Infinity}', "-Infinity"),
    "beyond-float": ('{"event":"before_step","episode":0,"step":0,"x":1e999999}', "1e999999"),
    "minus-beyond-float": ('{"event":"before_step","episode":0,"step":0,"x":-2e400}', "-2e400"),
}


def test_the_honest_trace_passes(tmp_path):
    assert main(["check-trace", str(trace(tmp_path, HONEST))]) == 0


@pytest.mark.parametrize(("text", "named"), HOSTILE.values(), ids=HOSTILE.keys())
def test_a_line_json_reads_but_that_is_not_plain_json_is_a_format_error(
    tmp_path, capsys, text, named
):
    path = trace(tmp_path, [text, line("after_step", 0, 0)])
    capsys.readouterr()
    assert main(["check-trace", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "line 4" in err[0]
    assert named in err[0]
    with pytest.raises(TraceFormatError):
        parse_line(text, 4)


def test_a_large_finite_number_is_a_number():
    record = parse_line('{"event":"before_step","episode":0,"step":0,"x":1.5e308,"y":-2.5}', 1)
    assert (record.event, record.episode, record.step) == ("before_step", 0, 0)


def test_nan_inside_a_string_is_just_text():
    record = parse_line('{"event":"before_step","episode":0,"step":0,"note":"NaN"}', 1)
    assert (record.event, record.episode, record.step) == ("before_step", 0, 0)
