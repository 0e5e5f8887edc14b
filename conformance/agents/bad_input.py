"""Agent targets that cannot be checked at all: ``check-agent`` exits 2 with one clear line.

Each is named by the corpus test as ``conformance/agents/bad_input.py:NAME``; ``BAD_INPUTS``
lists them with what the one line must say.
"""

from __future__ import annotations

from marlspec import EnvSpec


def raising_factory(spec: EnvSpec) -> object:
    """The factory itself raises (a missing checkpoint)."""
    raise FileNotFoundError("checkpoints/policy.pt")


def returns_a_non_agent(spec: EnvSpec) -> object:
    """The factory returns something without ``get_action`` (a config dict)."""
    return {"lr": 1e-3}


NOT_A_FACTORY = 42
"""Not callable at all."""


BAD_INPUTS: dict[str, str] = {
    "raising_factory": "the agent factory raised FileNotFoundError",
    "returns_a_non_agent": "has no get_action(request) method",
    "NOT_A_FACTORY": "is not callable",
    "no_such_attribute": "has no attribute 'no_such_attribute'",
}
"""Target attribute -> a phrase of the one line ``check-agent`` prints."""
