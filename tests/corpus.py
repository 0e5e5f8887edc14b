"""Loads the checker's own corpus (``conformance/envs``) for the tests."""

from __future__ import annotations

import sys
from pathlib import Path

CORPUS = Path(__file__).resolve().parent.parent / "conformance" / "envs"
if str(CORPUS) not in sys.path:
    sys.path.insert(0, str(CORPUS))

import mutants  # noqa: E402
import reference  # noqa: E402
import reference_aec  # noqa: E402

ReferenceEnv = reference.ReferenceEnv
ReferenceAecEnv = reference_aec.ReferenceAecEnv
ENV_MUTANTS = mutants.ENV_MUTANTS

__all__ = ["ENV_MUTANTS", "ReferenceAecEnv", "ReferenceEnv", "mutants"]
