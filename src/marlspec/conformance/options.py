"""The numeric options of the check functions, refused in one line when they mean nothing.

The CLI refuses ``--timeout nan`` or ``--action-budget-ms -1`` while parsing (exit 2); the Python
API and the pytest fixtures take the same options as plain arguments, where a NaN bound never
ends a wait (``elapsed > nan`` is never true) and a NaN budget passes every latency. A bound
longer than :data:`MAX_SECONDS` is refused too: ``check_env(..., timeout=1e7)`` ended in a raw
``OverflowError`` from the wait on the env's child (``poll`` takes at most about 24 days).
"""

from __future__ import annotations

import math

from marlspec.errors import LoadError

__all__ = ["MAX_SECONDS", "positive", "whole"]

MAX_SECONDS = 1e6
"""The longest bound or budget an option may give (about 11 days; ``marlspec check --timeout``
takes the same): waits take finite numbers, and the wait on a child takes at most ~24 days."""


def _shown(value: object) -> str:
    """``repr(value)``, but an int too long to read by its size (``repr`` of one of over 4,300
    digits raises; this module stays light: the CLI may read :data:`MAX_SECONDS` from it)."""
    if isinstance(value, int) and value.bit_length() > 64:
        return f"<an int of {value.bit_length()} bits>"
    try:
        text = " ".join(repr(value).split())  # one line, whatever the value's __repr__ gives
    except Exception:  # the value's own __repr__ failed
        text = f"<{type(value).__name__} whose repr() raised>"
    return text if len(text) <= 80 else text[:77] + "..."


def positive(name: str, value: object) -> float:
    """``value`` as a finite number above 0, and at most :data:`MAX_SECONDS` seconds: in
    milliseconds when ``name`` ends in ``_ms`` (``action_budget_ms``), else in seconds.

    Raises:
        LoadError: it is not one (NaN, infinity, 0, a negative number, too long, not a number).
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LoadError(f"{name} must be a number of seconds or milliseconds, got {_shown(value)}")
    # an int is compared as it is: one too large for a float (10**400) fails isfinite()
    if (isinstance(value, float) and not math.isfinite(value)) or not value > 0:
        raise LoadError(f"{name} must be finite and above 0, got {_shown(value)}")
    most, unit = (MAX_SECONDS * 1e3, "ms") if name.endswith("_ms") else (MAX_SECONDS, "s")
    if value > most:
        raise LoadError(f"{name} must be at most {most:g} {unit}, got {_shown(value)}")
    return float(value)


def whole(name: str, value: object, least: int = 0) -> int:
    """``value`` as an int of at least ``least``.

    Raises:
        LoadError: it is not one.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise LoadError(f"{name} must be an integer of at least {least}, got {_shown(value)}")
    return value
