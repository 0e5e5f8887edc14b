"""Read-only views of the data that crosses the env boundary.

The trainer freezes what an env returns once, at the edge, so no consumer can change a transition
another consumer (or a replay buffer) already holds, and an env that reuses its buffers cannot
rewrite history. Arrays are copied and marked read-only (or, by :func:`take_mapping`, marked
read-only in place when nothing but the handed-over dict can reach them); mappings become
:class:`ReadOnlyDict`
(a ``dict`` subclass, so ``gymnasium`` space checks and user code that expects a ``dict`` still
work); lists become tuples.
"""

from __future__ import annotations

import contextlib
import copy
import sys
from collections.abc import Iterable, Mapping
from typing import Any, NoReturn, TypeVar
from weakref import getweakrefcount

import numpy as np

from marlspec.errors import ReadOnlyError

__all__ = [
    "ALONE",
    "EMPTY",
    "ReadOnlyDict",
    "freeze",
    "freeze_infos",
    "freeze_mapping",
    "getrefcount",
    "take_mapping",
]

K = TypeVar("K")
V = TypeVar("V")

_IMMUTABLE_SCALARS = (int, float, complex, str, bytes, bool, type(None), np.generic)
_ndarray = np.ndarray
_SCALAR_TYPES = frozenset(
    {
        int,
        float,
        complex,
        str,
        bytes,
        bool,
        type(None),
        np.float32,
        np.float64,
        np.int64,
        np.int32,
        np.bool_,
    }
)


class ReadOnlyDict(dict[K, V]):
    """A ``dict`` whose mutating methods raise :class:`~marlspec.errors.ReadOnlyError` (a
    ``TypeError``).

    Subclassing ``dict`` (rather than returning a ``MappingProxyType``) keeps ``isinstance(x,
    dict)`` true, which ``gymnasium.spaces.Dict.contains`` and much user code rely on.
    """

    __slots__ = ()

    def _refuse(self, *_args: object, **_kwargs: object) -> NoReturn:
        raise ReadOnlyError("this mapping belongs to a marlspec contract and is read-only")

    __setitem__ = _refuse
    __delitem__ = _refuse
    __ior__ = _refuse
    clear = _refuse
    pop = _refuse
    popitem = _refuse
    setdefault = _refuse
    update = _refuse

    def __reduce__(self) -> tuple[Any, ...]:
        return (ReadOnlyDict, (dict(self),))

    def __copy__(self) -> ReadOnlyDict[K, V]:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> ReadOnlyDict[K, V]:
        return self


def freeze(value: Any) -> Any:
    """Return an immutable equivalent of ``value``.

    numpy arrays are copied and made read-only, dicts become :class:`ReadOnlyDict` with frozen
    values, lists and tuples become tuples of frozen items, immutable scalars pass through, and
    anything else is deep-copied (so later changes by its owner cannot reach the copy), or,
    when it cannot be copied (a lock, a generator), kept as it is.
    """
    kind = type(value)
    if kind is np.ndarray and not value.dtype.hasobject:
        frozen = value.copy()
        frozen.setflags(False)  # write=False, positional: the keyword costs a dict per call
        return frozen
    if kind in _SCALAR_TYPES or kind is ReadOnlyDict:
        return value
    if kind is dict:
        return ReadOnlyDict({k: freeze(v) for k, v in value.items()}) if value else EMPTY
    return _freeze_other(value)


def _freeze_other(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            return _freeze_objects(value)
        frozen = value.copy()
        frozen.setflags(write=False)
        return frozen
    if isinstance(value, (*_IMMUTABLE_SCALARS, ReadOnlyDict)):
        return value
    if isinstance(value, Mapping):
        return ReadOnlyDict({k: freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        items = tuple(freeze(v) for v in value)
        if isinstance(value, tuple) and hasattr(value, "_fields"):  # a named tuple stays one
            with contextlib.suppress(Exception):  # (gymnasium's GraphInstance: Graph spaces)
                return type(value)(*items)
        return items
    try:
        return copy.deepcopy(value)
    except Exception:  # cannot be copied (a lock, a generator): kept as it is, shared
        return value


def _freeze_objects(value: np.ndarray) -> np.ndarray:
    """A read-only copy of an array that holds Python objects, each of them frozen: a plain
    ``copy()`` would share them (a list in it stays the env's, which it may edit later)."""
    if value.dtype.names is not None:  # a structured dtype with object fields: a deep copy
        out: Any = copy.deepcopy(value)
    else:
        out = np.empty(value.shape, dtype=value.dtype)
        flat = out.reshape(-1)  # a view of the new (contiguous) array
        for index, item in enumerate(value.flat):
            flat[index] = freeze(item)
    out.setflags(False)
    return out  # type: ignore[no-any-return]


def freeze_mapping(items: Mapping[K, Any] | Iterable[tuple[K, Any]]) -> ReadOnlyDict[K, Any]:
    """Freeze every value of a mapping (or of ``(key, value)`` pairs) into a ReadOnlyDict.

    The two shapes nearly every env returns take one pass each: observations that are all plain
    arrays (copied, then marked read-only), and infos that are all empty dicts (one shared
    ``EMPTY``). Anything else goes value by value through :func:`freeze`.
    """
    if type(items) is dict:
        copies: dict[K, Any] = {}
        for key, value in items.items():  # one pass while every value is a plain array
            if type(value) is not _ndarray or value.dtype.hasobject:
                break
            frozen: Any = value.copy()
            frozen.setflags(False)  # write=False, positional
            copies[key] = frozen
        else:
            return ReadOnlyDict(copies)
        if (type(value) is dict or type(value) is ReadOnlyDict) and not value:
            return _empty_infos(items)  # the first value: infos, most likely all empty
    pairs = items.items() if isinstance(items, Mapping) else items
    out: dict[K, Any] = {}
    for key, value in pairs:  # the two common cases inline: arrays and empty info dicts
        kind = type(value)
        if kind is np.ndarray and not value.dtype.hasobject:
            frozen = value.copy()
            frozen.setflags(False)
            out[key] = frozen
        elif kind is dict and not value:
            out[key] = EMPTY
        else:
            out[key] = freeze(value)
    return ReadOnlyDict(out)


EMPTY: ReadOnlyDict[Any, Any] = ReadOnlyDict()
"""The shared empty read-only dict (most infos are empty)."""

_EMPTY_KINDS = frozenset({dict, ReadOnlyDict})
"""The types of an empty info that freezes to :data:`EMPTY` (marlspec's own envs hand out
``EMPTY`` itself)."""


class _LastEmpty:
    """The last all-empty infos :func:`freeze_mapping` froze: a template (each key to ``{}``)
    and the frozen mapping, shared while an env returns the same keys (one tuple: replaced, never
    changed, so a reader in another thread sees one or the other)."""

    pair: tuple[dict[Any, Any], ReadOnlyDict[Any, Any]] = ({}, EMPTY)


def freeze_infos(items: Mapping[K, Any]) -> ReadOnlyDict[K, Any]:
    """:func:`freeze_mapping` for an outcome's infos: when every value is an empty dict and the
    keys are those of the last such infos, the frozen mapping made then, shared (one C-level
    comparison; building one costs about five times that). Its key order is the first one's:
    every value is ``EMPTY``, so no key can be paired with the wrong value."""
    if type(items) is dict:
        template, frozen = _LastEmpty.pair
        try:  # dict equality compares each value with {}: a value's own __eq__ may raise
            same = items == template
        except Exception:
            same = False
        if same:
            return frozen
    return freeze_mapping(items)


def _empty_infos(items: dict[K, Any]) -> ReadOnlyDict[K, Any]:
    """:func:`freeze_mapping` of a dict whose first value is an empty dict (kept for
    :func:`freeze_infos` when every value is one)."""
    if _EMPTY_KINDS.issuperset(map(type, items.values())) and not any(items.values()):
        frozen = ReadOnlyDict(dict.fromkeys(items, EMPTY))
        _LastEmpty.pair = ({key: {} for key in items}, frozen)
        return frozen
    return ReadOnlyDict({k: freeze(v) for k, v in items.items()})


def take_mapping(items: dict[K, Any]) -> ReadOnlyDict[K, Any]:
    """:func:`freeze_mapping` of a dict handed over: its arrays are marked read-only in place,
    not copied, when nobody else can reach them.

    The caller must hold ``items`` in exactly one local variable and nowhere else (an env's
    step result, unpacked, its tuple dropped). The arrays are then taken, not copied, when the
    dict has no other holder and each value is a plain array that owns its memory and that only
    the dict holds: no other object, view, buffer or weak reference refers to it, so marking it
    read-only is seen by nobody but the record. Anything else (an env that keeps its dict, its
    arrays or a view of them, a reused buffer, a value that is not an array) is copied as
    :func:`freeze_mapping` copies it. Reference counts are what decide; :data:`_SOLE` is measured
    at import and checked there on a dict that must be taken and on two that must be copied
    (one held twice, one whose array is held twice); where that check fails nothing is taken.
    """
    if type(items) is dict and getrefcount(items) == _SOLE:
        for value in items.values():  # holders of each value: the dict and ``value``
            if (
                type(value) is not _ndarray
                or getrefcount(value) != _SOLE
                # memory it owns was allocated for it alone (base is then None): a view of it
                # would hold it, so its count would show it; memory it borrows (a view, a
                # buffer, foreign memory: base or not) may be written through its owner
                or not value.flags.owndata
                or getweakrefcount(value)
                or value.dtype.hasobject  # its objects may have other holders: frozen, copied
            ):
                return freeze_mapping(items)
            array: Any = value
            array.setflags(False)  # write=False, positional
        return ReadOnlyDict(items)
    return freeze_mapping(items)


def _measured_sole() -> int:
    """What ``getrefcount`` reads for an object with two holders, one of them the local read."""
    probe = object()
    held = [probe]  # a second holder  # noqa: F841 - held for the count
    return getrefcount(probe)


def _no_counts(obj: object) -> int:  # pragma: no cover - only where sys has no getrefcount
    return 0


getrefcount = getattr(sys, "getrefcount", None) or _no_counts
"""``sys.getrefcount``; an interpreter without it (PyPy) never takes an array (``_SOLE`` -1)."""

_SOLE = _measured_sole() if hasattr(sys, "getrefcount") else -1
"""``getrefcount`` of an object held by exactly two references (one a local variable)."""


def _measured_alone() -> int:
    """What ``getrefcount`` reads for an object held by one local variable only."""
    probe = object()
    return getrefcount(probe)


ALONE = _measured_alone() if hasattr(sys, "getrefcount") else -1
"""``getrefcount(x)`` when ``x`` is held by the caller's one local variable and nothing else: such
an object (a fresh dict a callee returned) can be handed on without a copy, since nobody else can
reach it. -1 (never) where ``sys`` has no ``getrefcount``; checked at import."""


def _take_works() -> bool:
    """Whether :func:`take_mapping` takes a sole dict's arrays and copies a shared one's."""
    fresh = {0: np.zeros(1)}
    taken = take_mapping(fresh)
    shared = np.zeros(1)
    kept = {0: shared}
    copied = take_mapping(kept)  # the array has a second holder: ``shared``
    twice = {0: np.zeros(1)}
    alias = twice  # the dict has a second holder: its array can be reached through it
    through = take_mapping(twice)
    return bool(
        not taken[0].flags.writeable
        and copied[0] is not shared
        and shared.flags.writeable
        and through[0] is not alias[0]
        and alias[0].flags.writeable
    )


if not _take_works():  # pragma: no cover - an interpreter whose counts differ: always copy
    _SOLE = -1


def _alone_works() -> bool:
    """Whether :data:`ALONE` tells a dict held by one local from one held twice."""
    fresh: dict[int, int] = {}
    alone = getrefcount(fresh) == ALONE
    alias = [fresh]  # a second holder
    return alone and getrefcount(alias[0]) != ALONE and getrefcount(fresh) != ALONE


if not _alone_works():  # pragma: no cover - an interpreter whose counts differ: always copy
    ALONE = -1
