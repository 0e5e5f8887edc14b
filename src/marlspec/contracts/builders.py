"""Positional constructors for the frozen records that skip the dataclass ``__init__``.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (it must get
past the frozen ``__setattr__``), which costs about as much per field as the rest of a small
record's life on the trainer's hot path. :func:`builder` makes a function that allocates the
object with ``object.__new__`` and stores each field through its slot's own descriptor
(``Cls.field.__set__``), the very store ``object.__setattr__`` ends in. The result is an
ordinary instance of the same class: equal to one built by ``__init__``, pickled and copied the
same way, and as frozen (its ``__setattr__`` is untouched). There is no ``__post_init__`` to
skip: the records have none (``builder`` refuses a class that has one).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["builder"]

T = TypeVar("T")


def builder(cls: type[T]) -> Callable[..., T]:
    """``build(*values)`` equal to ``cls(*values)``, every field given, in field order.

    Raises:
        TypeError: when ``cls`` is not a slotted dataclass without ``__post_init__``.
    """
    if not dataclasses.is_dataclass(cls) or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a slotted dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__ that a builder would skip")
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    # One generated line per field (as dataclasses generates __init__): a loop over the
    # setters would cost a third of the gain again.
    scope: dict[str, Any] = {"new": object.__new__, "cls": cls}
    lines = [f"def build({', '.join(names)}):", "    record = new(cls)"]
    for index, name in enumerate(names):
        scope[f"set_{index}"] = cls.__dict__[name].__set__
        lines.append(f"    set_{index}(record, {name})")
    lines.append("    return record")
    exec("\n".join(lines), scope)  # noqa: S102 - source built from the class's own field names
    build: Callable[..., T] = scope["build"]
    build.__qualname__ = build.__name__ = f"build_{cls.__name__}"
    build.__doc__ = f"A {cls.__name__} from every field, in order, without its __init__."
    return build
