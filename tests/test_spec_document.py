"""The normative document agrees with the machine-readable spec: clauses, levels, grammar."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from marlspec.spec import CLAUSES, SPEC_VERSION
from marlspec.spec.grammar import render

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "spec" / "marlspec-v1.md"
DESIGN = ROOT.parent / "shared" / "DESIGN.md"

HEADING = re.compile(r"^### ([A-Z]+-\d+) (.+)$", re.MULTILINE)
LEVEL = re.compile(r"^\*\*Level:\*\* (\S+)$", re.MULTILINE)


def clause_sections(text: str) -> list[tuple[str, str, str]]:
    """``(id, title, body)`` for every clause heading, in document order."""
    matches = list(HEADING.finditer(text))
    sections = []
    for i, match in enumerate(matches):
        end = matches[i + 1].start() if i + 1 < len(matches) else len(text)
        body = text[match.end() : end]
        body = re.split(r"^#{1,3} ", body, maxsplit=1, flags=re.MULTILINE)[0]
        sections.append((match.group(1), match.group(2), body))
    return sections


def code_block_under(text: str, heading: str) -> str:
    """The first fenced code block after the heading line that starts with ``heading``."""
    lines = text.splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(heading)]
    if not starts:
        raise AssertionError(f"no heading {heading!r}")
    rest = lines[starts[0] + 1 :]
    opening = next(i for i, line in enumerate(rest) if line.startswith("```"))
    closing = next(i for i in range(opening + 1, len(rest)) if rest[i].startswith("```"))
    return "\n".join(rest[opening + 1 : closing])


@pytest.fixture(scope="module")
def spec_text() -> str:
    return SPEC.read_text(encoding="utf-8")


def test_the_document_names_the_spec_version_of_the_package(spec_text):
    assert f"**Spec version:** `{SPEC_VERSION}`" in spec_text


def test_every_clause_in_the_table_has_a_heading_in_table_order(spec_text):
    ids = [clause_id for clause_id, _, _ in clause_sections(spec_text)]
    assert ids == list(CLAUSES)


def test_each_heading_title_is_the_table_title(spec_text):
    titles = {clause_id: title for clause_id, title, _ in clause_sections(spec_text)}
    wrong = {
        clause_id: (titles.get(clause_id), c.title)
        for clause_id, c in CLAUSES.items()
        if titles.get(clause_id) != c.title
    }
    assert wrong == {}


def test_each_clause_states_the_level_of_the_table(spec_text):
    levels = {}
    for clause_id, _, body in clause_sections(spec_text):
        found = LEVEL.findall(body)
        levels[clause_id] = found[0] if len(found) == 1 else found
    assert levels == {clause_id: c.level.value for clause_id, c in CLAUSES.items()}


def test_each_clause_has_a_statement_a_rationale_and_a_checker(spec_text):
    incomplete = [
        (clause_id, part)
        for clause_id, _, body in clause_sections(spec_text)
        for part in ("**Statement:**", "**Rationale:**", "**Checked by:**")
        if part not in body
    ]
    assert incomplete == []


def test_the_grammar_block_is_exactly_the_rendered_grammar(spec_text):
    assert code_block_under(spec_text, "### 3.2 Grammar") == render()


def test_the_design_grammar_is_the_rendered_grammar_up_to_whitespace():
    if not DESIGN.is_file():
        pytest.skip(f"{DESIGN} is not present (the shared design sketch lives outside the repo)")
    block = code_block_under(DESIGN.read_text(encoding="utf-8"), "## Event grammar (fixed)")

    def squeeze(text: str) -> str:
        return re.sub(r"\s+", " ", text).strip()

    assert squeeze(block) == squeeze(render())
