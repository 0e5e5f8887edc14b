"""The numeric options of the check functions, refused in one line when they mean nothing.

The CLI refuses ``--timeout nan`` or ``--action-budget-ms -1`` while parsing (exit 2); the Python
API and the pytest fixtures take the same options as plain arguments, where a NaN bound never
ends a wait (``elapsed > nan`` is never true) and a NaN budget passes every latency.
"""

from __future__ import annotations

import math

from marlspec.errors import LoadError

__all__ = ["positive", "whole"]


def positive(name: str, value: object) -> float:
    """``value`` as a finite number above 0.

    Raises:
        LoadError: it is not one (NaN, infinity, 0, a negative number, not a number).
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LoadError(f"{name} must be a number of seconds or milliseconds, got {value!r}")
    if not math.isfinite(value) or not value > 0:
        raise LoadError(f"{name} must be finite and above 0, got {value!r}")
    return float(value)


def whole(name: str, value: object, least: int = 0) -> int:
    """``value`` as an int of at least ``least``.

    Raises:
        LoadError: it is not one.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise LoadError(f"{name} must be an integer of at least {least}, got {value!r}")
    return value
