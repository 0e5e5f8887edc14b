"""Reference agents."""

from __future__ import annotations

from .random import RandomAgent

__all__ = ["RandomAgent"]
