"""The machine-readable spec: clause table and event grammar (single source for checks)."""

from __future__ import annotations

from typing import Final

from .clauses import CLAUSES, Clause, Family, Level, clause
from .grammar import GRAMMAR, render

__all__ = ["CLAUSES", "GRAMMAR", "SPEC_VERSION", "Clause", "Family", "Level", "clause", "render"]

SPEC_VERSION: Final = "1.0"
"""Version of ``spec/marlspec-v1.md`` this package implements."""
