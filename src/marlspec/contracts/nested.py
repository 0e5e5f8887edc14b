"""The arrays inside a dict, tuple or list value, each with its place and its frozen copy.

:func:`~marlspec.contracts.frozen.freeze` keeps a dict's keys and a list's or tuple's items in
their places (a dict becomes a ``ReadOnlyDict``, a list a tuple), so an array nested in an
observation (gymnasium ``Dict`` and ``Tuple`` spaces: ``{"image": ..., "vector": ...}``) and
its copy lie at the same path in the two. The integrity probe remembers such arrays by id past
its window (TC-7, ``envs/probe.py``).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

__all__ = ["NESTED", "UNPAIRED", "nested_arrays"]

NESTED = (dict, tuple, list)
"""The values whose arrays :func:`nested_arrays` finds (subclasses too: ``OrderedDict``, named
tuples); a ``Mapping`` that is not a dict is not read (reading it would run its own code)."""
UNPAIRED: Any = object()
"""The ``copy`` of :func:`nested_arrays` for the arrays of a value alone, with no copy."""

_ndarray = np.ndarray
_WHOLE: tuple[Any, ...] = ()


def nested_arrays(
    value: Any, copy: Any = UNPAIRED, *, most: int, deepest: int
) -> list[tuple[tuple[Any, ...], Any, Any]]:
    """The plain arrays in ``value`` (a dict, tuple or list: :data:`NESTED`), each as ``(path,
    array, its copy)``.

    Args:
        value: what to look into.
        copy: the frozen copy of ``value``, the copy of each array is what lies at the same
            path in it; an array whose copy is the array itself (nothing to compare) or is not
            an array is left out, and so is what only one of the two holds. ``UNPAIRED``: every
            array of ``value``, each with ``UNPAIRED`` as its copy.
        most: at most this many arrays, the first ones found (breadth first, each container in
            its own order).
        deepest: an array inside more than this many containers is not found.

    Returns:
        ``path`` is the keys and indexes that lead to the array (``("image",)``, ``(0, 1)``).
        The walk looks at ``most`` times ``deepest`` items at most, whatever ``value`` holds.
    """
    found: list[tuple[tuple[Any, ...], Any, Any]] = []
    queue: list[tuple[tuple[Any, ...], Any, Any]] = [(_WHOLE, value, copy)]
    bound = most * deepest
    index = 0
    while index < len(queue):
        path, item, frozen = queue[index]
        index += 1
        if type(item) is _ndarray:
            if frozen is UNPAIRED or (type(frozen) is _ndarray and frozen is not item):
                found.append((path, item, frozen))
                if len(found) >= most:
                    break
            continue
        room = bound - len(queue)
        if item is frozen or len(path) >= deepest or room <= 0:
            continue
        if isinstance(item, dict):
            if frozen is UNPAIRED:
                for key, inner in itertools.islice(item.items(), room):
                    queue.append(((*path, key), inner, UNPAIRED))
            elif isinstance(frozen, dict):
                for key, inner in itertools.islice(item.items(), room):
                    if (kept := frozen.get(key, UNPAIRED)) is not UNPAIRED:
                        queue.append(((*path, key), inner, kept))
        elif isinstance(item, tuple | list):
            if frozen is UNPAIRED:
                for at, inner in enumerate(itertools.islice(item, room)):
                    queue.append(((*path, at), inner, UNPAIRED))
            elif isinstance(frozen, tuple) and len(frozen) == len(item):
                pairs = zip(item, frozen, strict=False)  # as long: compared just above
                for at, (inner, kept) in enumerate(itertools.islice(pairs, room)):
                    queue.append(((*path, at), inner, kept))
    return found
