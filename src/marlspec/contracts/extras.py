"""Typed extension slots for transitions: user payloads without touching the trainer.

An environment (a ROS connector, a replayed bag) can attach typed payloads to each transition by
offering a ``marlspec_extras()`` method that returns frozen dataclass instances. They arrive in
``StepData.extras`` and ``ResetData.extras``, keyed by their type, never by a string::

    @dataclass(frozen=True, slots=True)
    class CommitIndices:
        applied: Mapping[str, int]

    commits = step_data.extras.get(CommitIndices)   # CommitIndices | None
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar, cast

__all__ = ["Extras"]

T = TypeVar("T")


def _is_frozen_dataclass(value: object) -> bool:
    params = getattr(type(value), "__dataclass_params__", None)
    return dataclasses.is_dataclass(value) and bool(getattr(params, "frozen", False))


class Extras:
    """An immutable set of typed payloads, at most one per payload type."""

    __slots__ = ("_items",)

    _items: dict[type[Any], object]

    def __init__(self, payloads: Iterable[object] = ()) -> None:
        items: dict[type[Any], object] = {}
        for payload in payloads:
            kind = type(payload)
            if not _is_frozen_dataclass(payload):
                raise TypeError(
                    f"extras payloads must be frozen dataclass instances, got {kind.__name__}; "
                    "declare it with @dataclass(frozen=True)"
                )
            if kind in items:
                raise ValueError(f"two extras payloads of type {kind.__name__} for one record")
            items[kind] = payload
        object.__setattr__(self, "_items", items)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("Extras is immutable")

    def __reduce__(self) -> tuple[type[Extras], tuple[list[object]]]:
        return (Extras, (list(self._items.values()),))

    def get(self, kind: type[T]) -> T | None:
        """The payload of type ``kind``, or ``None`` when absent."""
        return cast("T | None", self._items.get(kind))

    def __getitem__(self, kind: type[T]) -> T:
        try:
            return cast("T", self._items[kind])
        except KeyError:
            have = ", ".join(k.__name__ for k in self._items) or "none"
            raise KeyError(f"no extras payload of type {kind.__name__} (present: {have})") from None

    def __contains__(self, kind: object) -> bool:
        return kind in self._items

    def __iter__(self) -> Iterator[object]:
        return iter(self._items.values())

    def __len__(self) -> int:
        return len(self._items)

    def __bool__(self) -> bool:
        return bool(self._items)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Extras) and self._items == other._items

    def __hash__(self) -> int:
        return hash(tuple(self._items))

    def __repr__(self) -> str:
        return f"Extras({list(self._items.values())!r})"


EMPTY_EXTRAS = Extras()
