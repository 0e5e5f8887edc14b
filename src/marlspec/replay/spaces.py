"""Gymnasium spaces as plain values, so a recording can carry the spaces of the env it ran.

``space_to_value`` gives a structure of dicts, lists, numbers and arrays that the canonical
codec stores exactly; ``space_from_value`` rebuilds an equal space. Box, Discrete,
MultiDiscrete, MultiBinary, Dict and Tuple are supported; any other space is recorded by its
``repr`` and cannot be rebuilt (replaying such a recording is a clear error).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from .errors import ReplayError

__all__ = ["space_from_value", "space_to_value"]


def space_to_value(space: Any) -> dict[str, Any]:
    """A codec-friendly description of ``space``."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "low": np.asarray(space.low),
            "high": np.asarray(space.high),
            "dtype": np.dtype(space.dtype).str,
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    if isinstance(space, spaces.MultiDiscrete):
        return {
            "type": "MultiDiscrete",
            "nvec": np.asarray(space.nvec),
            "start": np.asarray(space.start),
            "dtype": np.dtype(space.dtype).str,
        }
    if isinstance(space, spaces.MultiBinary):
        return {"type": "MultiBinary", "n": [int(n) for n in np.atleast_1d(space.n)]}
    if isinstance(space, spaces.Dict):
        return {
            "type": "Dict",
            "spaces": [[key, space_to_value(sub)] for key, sub in space.spaces.items()],
        }
    if isinstance(space, spaces.Tuple):
        return {"type": "Tuple", "spaces": [space_to_value(sub) for sub in space.spaces]}
    return {"type": "unsupported", "repr": repr(space)}


def space_from_value(value: Any, what: str = "space") -> Any:
    """The space ``value`` describes.

    Raises:
        ReplayError: for a description of a space replay cannot rebuild.
    """
    try:
        kind = value["type"]
        if kind == "Box":
            return spaces.Box(
                low=np.array(value["low"]), high=np.array(value["high"]), dtype=value["dtype"]
            )
        if kind == "Discrete":
            return spaces.Discrete(value["n"], start=value["start"])
        if kind == "MultiDiscrete":
            return spaces.MultiDiscrete(
                np.array(value["nvec"]), dtype=value["dtype"], start=np.array(value["start"])
            )
        if kind == "MultiBinary":
            n = value["n"]
            return spaces.MultiBinary(n[0] if len(n) == 1 else list(n))
        if kind == "Dict":
            return spaces.Dict({key: space_from_value(sub, what) for key, sub in value["spaces"]})
        if kind == "Tuple":
            return spaces.Tuple([space_from_value(sub, what) for sub in value["spaces"]])
        if kind == "unsupported":
            raise ReplayError(
                f"the recording's {what} is {value['repr']}, which replay cannot rebuild "
                "(supported: Box, Discrete, MultiDiscrete, MultiBinary, Dict, Tuple)"
            )
    except (KeyError, TypeError, ValueError) as err:
        raise ReplayError(
            f"the recording's {what} is not a valid space description: {err}"
        ) from err
    raise ReplayError(f"the recording's {what} has an unknown space type {kind!r}")
