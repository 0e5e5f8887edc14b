"""An env's text cannot drive the terminal: control characters in what it raises are shown
escaped in the table on stderr (a red team's ``ESC[8m`` hid the FAIL line and the reproducer)."""

from __future__ import annotations

import json
from pathlib import Path

from cli_run import marlspec

ROOT = Path(__file__).resolve().parent.parent
ENVS = ROOT / "conformance" / "envs"

ENV = f"""
import sys
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv


class Hides(ReferenceEnv):
    def step(self, actions):
        raise ValueError("\\x1b[1A\\x1b[2K\\x1b[32mPASS\\x1b[8m")
"""


def test_control_characters_of_an_env_are_escaped_on_stderr(tmp_path: Path):
    (tmp_path / "hides.py").write_text(ENV, encoding="utf-8")
    out = marlspec(
        "check", "hides.py:Hides", "--json", "r.json", cwd=tmp_path, no_color=True, timeout=180
    )
    assert out.returncode == 1, out.stderr[-2000:]
    assert "\x1b" not in out.stderr
    assert "\\x1b" in out.stderr  # shown (a table cell may wrap it)
    assert "FAIL" in out.stderr
    report = json.loads((tmp_path / "r.json").read_text(encoding="utf-8"))
    assert any("\x1b[8m" in v["message"] for v in report["violations"])  # the JSON keeps it


def test_brackets_in_a_skipped_clauses_reason_are_printed_as_they_are():
    # a not-judged reason names the env by its target in brackets: an absolute path read as a
    # closing tag raised rich's MarkupError (exit 3, the failing report thrown away), a relative
    # one vanished from the output
    import io

    from rich.console import Console

    from marlspec.conformance.render import render_check_details
    from marlspec.conformance.report import CheckResult, CheckStatus, Report

    reasons = ["[/tmp/envs/bad.py:Env] not judged: x", "[conformance/e.py:E] [bold]y[/bold]"]
    checks = tuple(CheckResult(f"AG-{i}", CheckStatus.SKIP, r) for i, r in enumerate(reasons))
    report = Report("agent.py:A", (), checks, meta={"coverage": {"[red]z[/red]": True}})
    out = io.StringIO()
    render_check_details(report, Console(file=out, width=200), saved=None)
    text = out.getvalue()
    for reason in reasons:
        assert reason in text
    assert "[red]z[/red]" in text


LOUD = f"""
import sys
sys.path.insert(0, {str(ENVS)!r})
from reference import ReferenceEnv


class Loud(ReferenceEnv):
    def step(self, actions):
        raise ValueError("x" * 3_000_000)
"""


def test_a_huge_message_is_shortened_in_the_table_and_kept_whole_in_the_json(tmp_path: Path):
    # rich lays a cell out in time that grows with the square of its length: an env raising a
    # 24 MB message made the check's table take minutes (6.4 MB: 61 s), the search being done
    (tmp_path / "loud.py").write_text(LOUD, encoding="utf-8")
    out = marlspec(
        "check", "loud.py:Loud", "--json", "r.json", cwd=tmp_path, no_color=True, timeout=180
    )
    assert out.returncode == 1, out.stderr[-2000:]
    folded = "".join(ch for ch in out.stderr if not ch.isspace() and ch not in "│┃")  # one cell
    assert "morecharacters:theJSONreporthasthemall" in folded
    assert out.stderr.count("x") < 5_000
    report = json.loads((tmp_path / "r.json").read_text(encoding="utf-8"))
    assert any("x" * 3_000_000 in v["message"] for v in report["violations"])
