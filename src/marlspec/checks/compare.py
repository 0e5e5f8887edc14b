"""Structural equality of env values (arrays, dicts, tuples, scalars), NaN-aware."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["plain_scalar", "tensor_array", "values_equal"]

_OWN_VALUE: tuple[tuple[type, Any], ...] = (
    (float, float.__float__),
    (int, int.__index__),
    (str, str.__str__),
    (bytes, bytes.__bytes__),
    (complex, complex.__complex__),
)
"""Each builtin scalar type and its own method that returns an exact copy of the value."""
_EXACT = frozenset({float, int, bool, str, bytes, complex})


def plain_scalar(value: Any) -> Any:
    """``value`` itself, or, for an instance of a subclass of a builtin scalar type (``float``,
    ``int``, ``str``, ``bytes``, ``complex``; numpy's scalars aside), the exact base value it
    holds, read by the base type's own method: a subclass's ``__eq__``, ``__repr__`` or
    ``__float__`` cannot change what it is compared or shown as."""
    if type(value) in _EXACT or isinstance(value, np.generic):
        return value
    for base, own in _OWN_VALUE:
        if isinstance(value, base):
            return own(value)
    return value


def values_equal(a: Any, b: Any) -> bool:
    """Whether two observations, actions or infos hold the same value.

    Arrays must agree in dtype, shape and content (NaN equals NaN); mappings in keys and values;
    sequences item by item. Unlike ``==`` this never raises on arrays and never returns an array.
    """
    if a is b:
        return True
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return False
        if a.dtype != b.dtype or a.shape != b.shape:
            return False
        if a.dtype.kind != "O" and a.tobytes() == b.tobytes():  # same bits: equal, NaN or not
            return True
        if a.dtype.kind in "fc":
            return bool(np.array_equal(a, b, equal_nan=True))
        if a.dtype.kind == "O":
            return all(values_equal(x, y) for x, y in zip(a.flat, b.flat, strict=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(values_equal(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(values_equal(x, y) for x, y in zip(a, b, strict=True))
    # scalars (no array, mapping or sequence is one): a scalar subclass's == is not asked, and
    # arrays and observation dicts (the strict probe's TC-7 path, every step) skip the test
    a, b = plain_scalar(a), plain_scalar(b)
    if isinstance(a, float | np.floating) and isinstance(b, float | np.floating):
        return bool(a == b or (math.isnan(a) and math.isnan(b)))
    # an exotic type whose == raises (a tensor's is elementwise) is compared below, or not
    with contextlib.suppress(Exception):
        if a == b:
            return True
    return _same_array(a, b) or _same_state(a, b)


def _same_array(a: Any, b: Any) -> bool:
    """Whether two array-likes of one type (a torch tensor: ``__array__``, its ``==``
    elementwise) hold the same array, compared as arrays are (``np.asarray`` of each)."""
    kind = type(a)
    if kind is not type(b) or isinstance(a, type) or not hasattr(kind, "__array__"):
        return False
    first, second = tensor_array(a), tensor_array(b)
    return first is not None and second is not None and values_equal(first, second)


def tensor_array(value: Any) -> Any:
    """The numpy array an array-like converts to (``np.asarray``), or, for a torch tensor that
    refuses that (one that needs a gradient, or on a GPU), the array of ``value.detach().cpu()``;
    ``None`` when neither converts (a ``meta`` tensor, bfloat16: numpy has no such type)."""
    for convert in (np.asarray, _detached):  # the library's refusal: its own way to the host
        with contextlib.suppress(Exception):
            return convert(value)
    return None


def _detached(value: Any) -> Any:
    return np.asarray(value.detach().cpu())


_IDENTITY_EQ: Any = object.__eq__
"""``object.__eq__``: the ``==`` of a type that compares by identity."""


def _same_state(a: Any, b: Any) -> bool:
    """Whether two objects of one type whose ``==`` is identity (``object.__eq__``: numpy's
    ``Generator`` and bit generators, ``SeedSequence``, a plain class's instances) hold the same
    state, compared as their pickled form (``__reduce_ex__``) is: two copies of one value (an
    env's generator in its infos, once from each determinism run's process) are equal, as the
    same object is. Anything else that ``==`` called unequal stays unequal."""
    kind: Any = type(a)
    if kind is not type(b) or kind.__eq__ is not _IDENTITY_EQ:
        return False
    try:
        return values_equal(a.__reduce_ex__(4), b.__reduce_ex__(4))
    except (Exception, RecursionError):  # not reducible, or a state that holds itself
        return False
