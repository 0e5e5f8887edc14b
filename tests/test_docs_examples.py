"""The examples run, print what the docs say, and every Python block in the docs is one of them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from marlspec.spec.grammar import render

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
DOCS = ROOT / "docs"

EXPECTED_OUTPUT = {
    "quickstart.py": [
        "status: completed, episodes: 3, steps: 150",
        "findings: 0",
        "check-trace verdict: pass (314 events)",
    ],
    "custom_agent.py": [
        "status: completed",
        "GoalSeeker saw 2 episodes end",
        "BackgroundLearner learned from 58 transitions",
    ],
    "custom_callback.py": [
        "status: stopped (step budget reached), steps: 80",
        "episode 1: 30 steps, ended: stopped",
        "status: stopped (first arrival in episode 0), episodes: 1",
    ],
    "event_model.py": [
        "run raised ContractViolation: TC-5",
        "['agent saw step 0', 'callback saw step 0', 'agent saw step 1', 'callback saw step 1']",
        "  on_exception     episode=0 step=2\n  on_episode_end   episode=0 step=None",
        "check-trace verdict: pass\n"
        "on_exception: scope=step phase=validation source=validator origin_episode=0 origin_step=2",
        "status: failed, steps: 2",
        "check-trace verdict: pass\n"
        "on_exception: scope=run phase=after_step source=callback origin_episode=0 origin_step=1",
    ],
    "check_agent.py": [
        "verdict: pass",
        "AG-1: pass\nAG-2: pass\nAG-3: pass\nAG-4: pass\nAG-5: pass\nAG-6: pass\nAG-7: pass\n"
        "AG-8: pass",
    ],
    "check_env.py": [
        "verdict: fail",
        "violated clauses: ['TC-5']",
        "reproducer for TC-5: seed 0, 1 step(s)",
        "replayed: ['TC-5']",
        "fixed: pass, not exercised: ['API-2', 'SP-3']",
    ],
    "pytest_fixtures.py": ["2 passed"],
    "qmix_agent.py": [
        "status: completed, steps: 600",
        "updates: 23, published: 23, pending: 0",
        "epsilon now: 0.05",
    ],
    "reading_a_finding.py": [
        "collect: 1 violation(s), 4 warning(s)",
        "strict: ContractViolation TC-5, findings ['TC-5']",
        "check_trace: fail, EV-5 at line 4",
        "marlspec check-trace exit code: 1, verdict: fail",
    ],
}

PYTHON_BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)


def example_files() -> list[Path]:
    return sorted(EXAMPLES.glob("*.py"))


def python_blocks() -> list[tuple[str, int, str]]:
    """``(doc name, block number, code)`` for every fenced python block in docs/*.md."""
    blocks = []
    for doc in sorted(DOCS.glob("*.md")):
        for number, match in enumerate(PYTHON_BLOCK.finditer(doc.read_text("utf-8")), start=1):
            blocks.append((doc.name, number, match.group(1)))
    return blocks


def test_every_example_has_an_expected_output_and_every_expectation_an_example():
    assert sorted(p.name for p in example_files()) == sorted(EXPECTED_OUTPUT)


@pytest.mark.parametrize("name", sorted(EXPECTED_OUTPUT))
def test_the_example_runs_and_prints_what_the_docs_say(name, tmp_path):
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    missing = [line for line in EXPECTED_OUTPUT[name] if line not in result.stdout]
    assert missing == [], result.stdout


def test_the_docs_have_python_examples():
    assert {doc for doc, _, _ in python_blocks()} >= {
        "quickstart.md",
        "event-model.md",
        "writing-an-agent.md",
        "writing-a-callback.md",
        "reading-a-finding.md",
    }


@pytest.mark.parametrize(
    ("doc", "number", "code"),
    [
        pytest.param(doc, number, code, id=f"{doc}-{number}")
        for doc, number, code in python_blocks()
    ],
)
def test_each_python_block_in_the_docs_is_verbatim_in_an_example(doc, number, code):
    sources = [path.read_text("utf-8") for path in sorted(EXAMPLES.rglob("*.py"))]
    assert any(code in source for source in sources), (
        f"python block {number} of docs/{doc} is not in any examples/*.py file"
    )


def test_the_event_model_page_shows_the_rendered_grammar():
    page = (DOCS / "event-model.md").read_text("utf-8")
    assert f"```text\n{render()}\n```" in page
