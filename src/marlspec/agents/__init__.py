"""Reference agents."""

from __future__ import annotations

from .random import RandomAgent, random_agent

__all__ = ["RandomAgent", "random_agent"]
