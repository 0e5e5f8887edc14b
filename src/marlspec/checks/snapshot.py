"""Copies of an env's spaces as first seen: SP-2 for a space changed in place.

The SP-2 query (:func:`~marlspec.checks.spaces.stability_findings`) asks the env for its spaces
and compares each answer with the object it answered first; an answer that *is* that object
passes by identity. A space edited in place (``action_space(a).n = 2``,
``observation_space(a).high[:] = 6``) is still that object, and the spec holds it too, so it
passed. A :class:`SpaceSnapshot` keeps a deep copy of every space of a spec, taken when the env
is adapted (:func:`first_seen`), and compares the spec's own objects with their copies.

That is a comparison per space, so the space validator (the strict trainer's guard, whose
per-step cost is measured) makes it at chosen times: at each reset, at the step that ends an
episode and at every :data:`SNAPSHOT_EVERY`-th step of an episode; a change undone before the
next comparison is not seen there. The env host of ``marlspec check`` compares after every
reset and step (a few microseconds a call, next to a call's round trip to the env's process).
A space whose copy is not equal to it when taken (a class without ``==``, one that cannot be
copied) is not compared.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from marlspec.contracts.env_spec import EnvSpec

from .findings import Finding, brief

__all__ = ["SNAPSHOT_EVERY", "SpaceSnapshot", "first_seen"]

SNAPSHOT_EVERY = 64
"""The space validator compares a snapshot at every this many steps of an episode (and at
each reset and episode end)."""

_MAX_SNAPSHOTS = 64


class SpaceSnapshot:
    """A copy of each observation and action space of ``spec``, compared on request.

    Args:
        spec: the spec whose space objects are watched (the env's own objects).
    """

    __slots__ = ("_copies", "_differs", "spec")

    def __init__(self, spec: EnvSpec) -> None:
        self.spec = spec
        # per watched space: what the finding names, the space, its copy and its test
        self._copies: list[tuple[str, str, Any, Any, Callable[[], bool]]] = []
        for kind, table in (
            ("observation", spec.observation_spaces),
            ("action", spec.action_spaces),
        ):
            for agent, space in table.items():
                kept = _copy(space)
                if kept is not None:
                    self._copies.append((kind, agent, space, kept, _unchanged(space, kept)))
        self._differs = [False] * len(self._copies)
        """Per copy, whether its space differed from it at the last comparison."""

    def findings(self, when: str) -> list[Finding]:
        """SP-2 for every space that no longer equals its copy as first seen, ``when`` saying
        when it was compared; a change is reported once (again only after the space was seen
        equal to its copy in between: changed back, then changed again)."""
        found = []
        differs = self._differs
        for index, (kind, agent, space, kept, unchanged) in enumerate(self._copies):
            if unchanged():
                differs[index] = False
                continue
            if differs[index]:
                continue
            differs[index] = True
            found.append(
                Finding(
                    "SP-2",
                    f"{kind}_space({agent!r}) was changed in place (the same object, edited): "
                    f"{_shown(kept)} when the env was adapted, {_shown(space)} when compared "
                    f"{when}; spaces must not change (networks and buffers were sized from "
                    "the first): keep each space as declared, and say what changes (legal "
                    "moves, bounds) in the observation or an action mask",
                    agent=str(agent),
                )
            )
        return found


_SNAPSHOTS: dict[int, SpaceSnapshot] = {}


def first_seen(spec: EnvSpec) -> SpaceSnapshot:
    """The snapshot of ``spec``'s spaces, taken now when it has none yet (the adapters take it
    when they read the spec, so that it is the spaces as first seen). The newest
    ``_MAX_SNAPSHOTS`` are kept."""
    snapshot = _SNAPSHOTS.get(id(spec))
    if snapshot is None or snapshot.spec is not spec:
        while len(_SNAPSHOTS) >= _MAX_SNAPSHOTS:
            del _SNAPSHOTS[next(iter(_SNAPSHOTS))]
        snapshot = _SNAPSHOTS[id(spec)] = SpaceSnapshot(spec)
    return snapshot


def _copy(space: Any) -> Any:
    """A deep copy of ``space`` that equals it, or ``None`` (nothing to compare it with)."""
    if space is None:
        return None
    try:
        kept = copy.deepcopy(space)
    except Exception:  # a space holding a lock, a handle: not comparable
        return None
    return kept if _same(space, kept) else None


def _unchanged(space: Any, kept: Any) -> Callable[[], bool]:
    """The test of whether ``space`` still equals ``kept`` (:func:`_same`), with a fast path
    for gymnasium's Box and Discrete while their attributes are the objects they had: a Box's
    bounds compared by their bytes, a Discrete's ``n`` and ``start`` by identity (numbers are
    immutable); anything else (an attribute reassigned) is compared in full."""
    kind = type(space)
    if kind is spaces.Discrete:
        n, start = space.n, space.start

        def discrete() -> bool:
            return (space.n is n and space.start is start) or _same(space, kept)

        return discrete
    if kind is spaces.Box and type(space.low) is np.ndarray and type(space.high) is np.ndarray:
        low, high, dtype, shape = space.low, space.high, space.dtype, space.shape
        low_bytes, high_bytes = low.tobytes(), high.tobytes()

        def box() -> bool:
            return (
                space.low is low
                and space.high is high
                and space.dtype is dtype
                and low.tobytes() == low_bytes
                and high.tobytes() == high_bytes
                and space.shape == shape
            ) or _same(space, kept)

        return box
    return functools.partial(_same, space, kept)


def _same(space: Any, kept: Any) -> bool:
    """Whether ``space`` equals its copy: exactly for gymnasium's Box (its ``==`` is
    ``allclose``) and Discrete, and in Dict and Tuple spaces of them; ``==`` for the rest. A
    space whose comparison raises is not the same."""
    kind = type(space)
    try:
        if kind is not type(kept):
            return False
        if kind is spaces.Box:
            return (
                space.shape == kept.shape
                and space.dtype == kept.dtype
                and _same_array(space.low, kept.low)
                and _same_array(space.high, kept.high)
            )
        if kind is spaces.Discrete:
            return bool(space.n == kept.n and space.start == kept.start)
        if kind is spaces.Dict:
            return space.spaces.keys() == kept.spaces.keys() and all(
                _same(sub, kept.spaces[key]) for key, sub in space.spaces.items()
            )
        if kind is spaces.Tuple:
            return len(space.spaces) == len(kept.spaces) and all(
                _same(sub, other) for sub, other in zip(space.spaces, kept.spaces, strict=True)
            )
        return bool(space == kept)
    except Exception:  # a space that cannot be compared now (an attribute replaced)
        return False


def _same_array(now: Any, kept: Any) -> bool:
    if type(now) is np.ndarray and type(kept) is np.ndarray:
        return (
            now.shape == kept.shape and now.dtype == kept.dtype and now.tobytes() == kept.tobytes()
        )
    return bool(np.array_equal(now, kept))


def _shown(space: Any) -> str:
    """``space`` as it is now (a Box's repr shows the bounds it was built with)."""
    if type(space) is spaces.Box:
        return f"Box({_bound(space.low)}, {_bound(space.high)}, {space.shape}, {space.dtype})"
    return brief(space, 200)


def _bound(values: Any) -> str:
    """A Box bound: its one value when uniform, else the array."""
    try:
        flat = np.asarray(values).ravel()
        uniform = bool(flat.size and (flat == flat[0]).all())
    except Exception:  # a bound replaced by something that is not an array
        uniform = False
    return brief(flat[0].item()) if uniform else brief(values, 120)
