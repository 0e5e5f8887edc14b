"""Actions for the checker: Hypothesis strategies drawn from action spaces, masks honoured.

Common spaces get structured strategies, so Hypothesis shrinks towards simple actions (the
lowest index, zeros); any other space falls back to the space's own ``sample`` with a drawn seed.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from gymnasium import spaces

from marlspec.checks.findings import brief

from .transfer import Unpicklable

if TYPE_CHECKING:  # imported where a strategy is built: the env's child never needs it
    from hypothesis import strategies as st

__all__ = ["Mask", "action_mask", "action_strategy", "fallback_action", "read_mask"]

_FLOAT_SPAN = 1e3


@dataclass(frozen=True, slots=True)
class Mask:
    """What an agent's ``action_mask`` gives the checker.

    Attributes:
        usable: the mask to draw with: an ``int8`` array of 0/1 per action of a ``Discrete``
            space, nested tuples of them (one per sub-action) for a ``MultiDiscrete`` space;
            ``None`` when there is none, or none that fits.
        problem: why the env's mask does not fit its action space (clause API-9), else ``None``.
    """

    usable: np.ndarray | tuple[Any, ...] | None
    problem: str | None = None


_NONE = Mask(None)


def read_mask(observation: Any, info: Any, space: Any) -> Mask:
    """The ``action_mask`` of an observation dict or of an info, checked against ``space``.

    A ``Discrete(n)`` mask is PettingZoo's: ``n`` entries, each 0 or 1 (bool, int or float); a
    ``MultiDiscrete`` one is gymnasium's: a tuple (or list) of such masks, one per sub-action,
    nested as ``nvec`` is. A mask of any other space is not used, and not judged.
    """
    if isinstance(observation, Mapping) and "action_mask" in observation:
        raw, where = observation["action_mask"], "observation"
    elif isinstance(info, Mapping) and "action_mask" in info:
        raw, where = info["action_mask"], "info"
    else:
        return _NONE
    try:
        if isinstance(space, spaces.Discrete):
            return Mask(_fitting(raw, int(space.n)))
        if isinstance(space, spaces.MultiDiscrete):
            return Mask(_fitting_multi(raw, np.asarray(space.nvec)))
    except _Unfit as unfit:
        return Mask(None, f"the {where}'s action_mask {unfit}")
    return _NONE


class _Unfit(Exception):
    """Why a mask does not fit (the exception's text)."""


def _fitting(raw: Any, n: int) -> np.ndarray:
    """``raw`` as an ``int8`` mask of ``n`` entries of 0 or 1.

    Raises:
        _Unfit: it is not one, with what it is instead.
    """
    try:
        values = np.asarray(raw)
    except Exception as err:  # an array-like whose conversion raises
        raise _Unfit(f"is {brief(raw)}, which numpy cannot read ({type(err).__name__})") from None
    if isinstance(raw, Unpicklable):  # a torch tensor, a value of the env's own class
        raise _Unfit(
            f"is a {raw.type_name}, which the checker's process cannot read (values of the "
            "standard library, numpy and gymnasium cross to it, others as placeholders)"
        )
    if values.dtype.kind == "O":
        raise _Unfit(f"is {brief(raw)}, not an array of 0 and 1")
    if values.dtype.kind not in "biuf":
        raise _Unfit(f"is {brief(raw)}, of dtype {values.dtype}, not an array of 0 and 1")
    if values.ndim == 0:
        raise _Unfit(f"is a scalar ({brief(raw)}), not an array of {n} entries")
    if values.shape != (n,):
        got = f"{values.shape[0]} entries" if values.ndim == 1 else f"shape {values.shape}"
        raise _Unfit(f"has {got}, not {n} entries")
    if not np.isin(values, (0, 1)).all():
        raise _Unfit(f"holds values other than 0 and 1 ({brief(raw)})")
    return values.astype(np.int8)


def _fitting_multi(raw: Any, nvec: np.ndarray) -> tuple[Any, ...]:
    """``raw`` as gymnasium's mask of a ``MultiDiscrete(nvec)`` space: nested tuples, as
    ``nvec`` is, of the masks of its sub-actions.

    Raises:
        _Unfit: it is not one, with what it is instead.
    """
    if isinstance(raw, np.ndarray) and raw.dtype != object and raw.ndim == nvec.ndim + 1:
        raw = list(raw)  # one row per sub-action: square nvec, given as one array
    if not isinstance(raw, tuple | list) or len(raw) != len(nvec):
        size = len(raw) if isinstance(raw, tuple | list) else None
        raise _Unfit(
            f"is {brief(raw)}"
            + (f" ({size} masks)" if size is not None else "")
            + f", not a tuple of {len(nvec)} masks, one per sub-action (gymnasium's convention)"
        )
    if nvec.ndim > 1:
        return tuple(_fitting_multi(part, sub) for part, sub in zip(raw, nvec, strict=True))
    out = []
    for i, (part, n) in enumerate(zip(raw, nvec, strict=True)):
        try:
            out.append(_fitting(part, int(n)))
        except _Unfit as unfit:
            raise _Unfit(f"for sub-action {i} {unfit}") from None
    return tuple(out)


def action_mask(observation: Any, info: Any, space: Any) -> np.ndarray | tuple[Any, ...] | None:
    """The usable ``action_mask`` of an observation dict or of an info (``None``: none, or
    one that does not fit ``space``; see :func:`read_mask`)."""
    return read_mask(observation, info, space).usable


def _legal(mask: np.ndarray, start: int) -> list[int]:
    """The actions ``mask`` allows, from ``start`` on."""
    return [start + int(i) for i in np.flatnonzero(mask)]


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


def _choice(start: int, n: int, mask: np.ndarray | None) -> st.SearchStrategy[int]:
    """One of ``n`` actions from ``start``, among those ``mask`` allows (``start`` when it
    allows none, as gymnasium's ``sample`` gives)."""
    from hypothesis import strategies as st

    if mask is None:
        return st.integers(start, start + n - 1)  # ints: numpy's int64 sum may wrap
    legal = _legal(mask, start)
    return st.sampled_from(legal) if legal else st.just(start)


def _flat_masks(mask: tuple[Any, ...] | None, size: int) -> list[np.ndarray | None]:
    """A ``MultiDiscrete`` mask's sub-action masks in ``nvec``'s C order (``None`` each when
    there is no mask)."""
    if mask is None:
        return [None] * size
    flat: list[np.ndarray | None] = []
    stack: list[Any] = [mask]
    while stack:
        item = stack.pop()
        if isinstance(item, tuple):
            stack.extend(reversed(item))
        else:
            flat.append(item)
    return flat


def action_strategy(
    space: Any, mask: np.ndarray | tuple[Any, ...] | None = None, *, numpy: bool = False
) -> st.SearchStrategy[Any]:
    """A strategy of valid actions for ``space``, honouring ``mask`` (a usable mask of a
    ``Discrete`` or ``MultiDiscrete`` space, :func:`read_mask`).

    A ``Discrete`` action is a Python ``int``, or with ``numpy`` the numpy integer
    ``space.sample()`` gives (``numpy.int64``), in a ``Dict`` or ``Tuple`` space too; the
    other spaces' actions are numpy arrays either way, as ``sample()``'s are.
    """
    from hypothesis import strategies as st

    if isinstance(space, spaces.Discrete):
        usable = mask if isinstance(mask, np.ndarray) else None
        choice = _choice(int(space.start), int(space.n), usable)
        return choice.map(np.dtype(space.dtype).type) if numpy else choice
    if isinstance(space, spaces.MultiDiscrete):
        nvec = np.asarray(space.nvec).reshape(-1)
        starts = np.asarray(space.start).reshape(-1)
        masks = _flat_masks(mask if isinstance(mask, tuple) else None, len(nvec))
        return st.tuples(
            *[_choice(int(s), int(v), m) for s, v, m in zip(starts, nvec, masks, strict=True)]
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
        return st.fixed_dictionaries(
            {k: action_strategy(v, numpy=numpy) for k, v in space.spaces.items()}
        )
    if isinstance(space, spaces.Tuple):
        return st.tuples(*[action_strategy(s, numpy=numpy) for s in space.spaces])
    return st.integers(0, 2**32 - 1).map(lambda seed: fallback_action(space, seed, mask))


def fallback_action(space: Any, seed: int, mask: np.ndarray | tuple[Any, ...] | None = None) -> Any:
    """A valid action sampled from a seeded copy of ``space`` (deterministic for a seed),
    honouring ``mask`` (a usable one, :func:`read_mask`)."""
    own = copy.deepcopy(space)
    own.seed(seed)
    if isinstance(space, spaces.Discrete) and isinstance(mask, np.ndarray):
        return own.sample(mask=mask)
    if isinstance(space, spaces.MultiDiscrete) and isinstance(mask, tuple):
        return own.sample(mask=mask)
    return own.sample()
