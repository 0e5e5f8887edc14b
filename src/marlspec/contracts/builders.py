"""Positional constructors for the frozen records that skip the dataclass ``__init__``.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__`` (it must get
past the frozen ``__setattr__``), and calling a slot descriptor's ``__set__`` instead (the first
version of this module) still costs a C call with an argument tuple per field: together about as
much as the rest of a small record's life on the trainer's hot path.

:func:`builder` makes a function that allocates the object as an instance of a generated
*twin*: a plain class with the very same ``__slots__`` and no ``__setattr__`` of its own, so each
field is one ordinary attribute store (the interpreter's slot store), and then re-classes it to
the record (``__class__`` assignment, which CPython allows between classes of the same slot
layout and checks). The result is an ordinary instance of the record class: equal to one built
by ``__init__``, pickled and copied the same way, and as frozen (its ``__setattr__`` is the
record's). There is no ``__post_init__`` to skip: the records have none (``builder`` refuses a
class that has one, a class that is not a slotted dataclass, and one whose layout the twin
cannot reproduce, such as a subclass of another slotted class).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

__all__ = ["builder"]

T = TypeVar("T")


def builder(cls: type[T], fixed: Mapping[str, object] | None = None) -> Callable[..., T]:
    """``build(*values)`` equal to ``cls(*values)``, every field given, in field order.

    Args:
        cls: the record class.
        fixed: fields set to these values whatever is passed for them (the trainer's masks:
            ``NOT_CAPTURED`` for a part nobody declared); the builder still takes every field.

    Raises:
        TypeError: when ``cls`` is not a slotted dataclass without ``__post_init__`` whose only
            base is ``object``, or ``fixed`` names a field it does not have.
    """
    if not dataclasses.is_dataclass(cls) or "__slots__" not in cls.__dict__:
        raise TypeError(f"{cls.__name__} is not a slotted dataclass")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__} has a __post_init__ that a builder would skip")
    if cls.__bases__ != (object,):
        raise TypeError(f"{cls.__name__} has a base class: a twin cannot share its layout")
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    slots = tuple(cls.__dict__["__slots__"])
    if sorted(names) != sorted(slots):
        raise TypeError(f"{cls.__name__} has slots that are not its init fields")
    fixed = dict(fixed or {})
    unknown = sorted(set(fixed).difference(names))
    if unknown:
        raise TypeError(f"{cls.__name__} has no fields {unknown} to fix")
    twin = type(f"_{cls.__name__}Twin", (), {"__slots__": slots, "__module__": __name__})
    # One generated line per field (as dataclasses generates __init__): plain attribute stores
    # on the twin, then one __class__ assignment.
    # twin() rather than object.__new__(twin): the twin has no __new__ or __init__ of its own,
    # and a type call skips the checks of the __new__ wrapper (measured: a third cheaper)
    scope: dict[str, Any] = {"twin": twin, "cls": cls}
    scope.update((f"fixed_{name}", value) for name, value in fixed.items())
    lines = [f"def build({', '.join(names)}):", "    record = twin()"]
    lines += [
        f"    record.{name} = fixed_{name}" if name in fixed else f"    record.{name} = {name}"
        for name in names
    ]
    lines += ["    record.__class__ = cls", "    return record"]
    exec("\n".join(lines), scope)  # noqa: S102 - source built from the class's own field names
    build: Callable[..., T] = scope["build"]
    build.__qualname__ = build.__name__ = f"build_{cls.__name__}"
    build.__doc__ = f"A {cls.__name__} from every field, in order, without its __init__."
    build(*[None] * len(names))  # the layouts agree, or __class__ assignment raises TypeError
    return build
