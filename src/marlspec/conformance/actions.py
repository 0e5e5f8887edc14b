"""Actions for the checker: Hypothesis strategies drawn from action spaces, masks honoured.

Common spaces get structured strategies, so Hypothesis shrinks towards simple actions (the
lowest index, zeros); any other space falls back to the space's own ``sample`` with a drawn seed.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from gymnasium import spaces

if TYPE_CHECKING:  # imported where a strategy is built: the env's child never needs it
    from hypothesis import strategies as st

__all__ = ["action_mask", "action_strategy", "fallback_action"]

_FLOAT_SPAN = 1e3


def action_mask(observation: Any, info: Mapping[str, Any]) -> np.ndarray | None:
    """The ``action_mask`` of an observation dict or of an info, if there is one."""
    if isinstance(observation, Mapping) and "action_mask" in observation:
        return np.asarray(observation["action_mask"], dtype=np.int8)
    if isinstance(info, Mapping) and "action_mask" in info:
        return np.asarray(info["action_mask"], dtype=np.int8)
    return None


def _box(space: spaces.Box) -> st.SearchStrategy[Any]:
    from hypothesis import strategies as st

    low = np.broadcast_to(space.low, space.shape).astype(np.float64)
    high = np.broadcast_to(space.high, space.shape).astype(np.float64)
    low = np.where(
        np.isfinite(low), low, np.where(np.isfinite(high), high - _FLOAT_SPAN, -_FLOAT_SPAN)
    )
    high = np.where(np.isfinite(high), high, low + 2 * _FLOAT_SPAN)
    dtype = space.dtype
    elements: list[st.SearchStrategy[Any]]
    if np.issubdtype(dtype, np.integer):  # the bounds as exact ints (float64 rounds int64's)
        exact_low = np.broadcast_to(space.low, space.shape).flat
        exact_high = np.broadcast_to(space.high, space.shape).flat
        elements = [
            st.integers(int(lo), int(hi)) for lo, hi in zip(exact_low, exact_high, strict=True)
        ]
    else:
        width: Literal[32, 64] = 32 if dtype == np.float32 else 64
        elements = [
            st.floats(
                float(np.float32(lo)) if width == 32 else float(lo),
                float(np.float32(hi)) if width == 32 else float(hi),
                allow_nan=False,
                allow_infinity=False,
                width=width,
            )
            for lo, hi in zip(low.flat, high.flat, strict=True)
        ]
    return st.tuples(*elements).map(
        lambda values: np.asarray(values, dtype=dtype).reshape(space.shape)
    )


def action_strategy(space: Any, mask: np.ndarray | None = None) -> st.SearchStrategy[Any]:
    """A strategy of valid actions for ``space`` (honouring ``mask`` for Discrete spaces)."""
    from hypothesis import strategies as st

    if isinstance(space, spaces.Discrete):
        start, n = int(space.start), int(space.n)
        if mask is not None:
            legal = [start + int(i) for i in np.flatnonzero(mask[:n])]
            return st.sampled_from(legal) if legal else st.just(start)
        return st.integers(start, start + n - 1)
    if isinstance(space, spaces.MultiDiscrete):
        nvec = np.asarray(space.nvec).reshape(-1)
        starts = np.asarray(space.start).reshape(-1)
        return st.tuples(
            *[
                st.integers(int(s), int(s) + int(v) - 1)  # ints: numpy's int64 sum may wrap
                for s, v in zip(starts, nvec, strict=True)
            ]
        ).map(lambda values: np.asarray(values, dtype=space.dtype).reshape(space.shape))
    if isinstance(space, spaces.MultiBinary):
        size = int(np.prod(space.shape))
        return st.lists(st.integers(0, 1), min_size=size, max_size=size).map(
            lambda values: np.asarray(values, dtype=space.dtype).reshape(space.shape)
        )
    if (
        isinstance(space, spaces.Box)
        and space.shape is not None
        and int(np.prod(space.shape)) <= 256
    ):
        return _box(space)
    if isinstance(space, spaces.Dict):
        return st.fixed_dictionaries({k: action_strategy(v) for k, v in space.spaces.items()})
    if isinstance(space, spaces.Tuple):
        return st.tuples(*[action_strategy(s) for s in space.spaces])
    return st.integers(0, 2**32 - 1).map(lambda seed: fallback_action(space, seed, mask))


def fallback_action(space: Any, seed: int, mask: np.ndarray | None = None) -> Any:
    """A valid action sampled from a seeded copy of ``space`` (deterministic for a seed)."""
    own = copy.deepcopy(space)
    own.seed(seed)
    if mask is not None and isinstance(space, spaces.Discrete):
        return own.sample(mask=mask)
    return own.sample()
