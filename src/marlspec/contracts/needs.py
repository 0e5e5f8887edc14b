"""What listeners read: the trainer captures and freezes only what someone declared.

A listener (validator, agent, callback) may declare, as a class or instance attribute
``reads: Needs``, which optional parts of the records it reads. The trainer takes the union over
everyone that is handed records and captures only that: without ``Needs.STATE`` it never calls
``env.state()``, without ``Needs.INFOS`` it does not copy infos, and so on. A listener that does
not declare reads everything (``Needs.ALL``, the full record), so undeclared code behaves as it
always did. What is delivered is still frozen (read-only copies, TC-7 guarantees); a part nobody
declared holds :data:`NOT_CAPTURED`, which raises :class:`~marlspec.errors.NotCapturedError` as
soon as it is used, never a plausible but wrong value.

The indices, ``agents``, ``actions``, ``rewards``, ``terminations``, ``truncations`` and
``next_agents`` are always captured: they are cheap, and the trainer needs them itself.
"""

from __future__ import annotations

import enum
from typing import Any, NoReturn

from marlspec.errors import NotCapturedError

__all__ = ["NOT_CAPTURED", "Needs", "needs_of"]


class Needs(enum.Flag):
    """The optional parts of ``ResetData``, ``StepStart``, ``StepData`` and ``ActionRequest``."""

    NONE = 0
    """Only the always-captured fields (indices, agents, actions, rewards, flags)."""
    OBSERVATIONS = enum.auto()
    """``observations`` and ``next_observations``: read-only copies of what the env returned (or
    its own arrays, made read-only, when nobody else can reach them: ``take_mapping``)."""
    INFOS = enum.auto()
    """``infos``: read-only copies of the env's info dicts (an ``action_mask`` lives here)."""
    STATE = enum.auto()
    """``state`` and ``next_state``: ``env.state()``, read after every reset and step."""
    EXTRAS = enum.auto()
    """``extras``: the env's ``marlspec_extras()``, read after every reset and step."""
    ALL = OBSERVATIONS | INFOS | STATE | EXTRAS
    """The full record: what a listener that declares nothing gets."""


def needs_of(listener: object) -> Needs:
    """``listener.reads``, or ``Needs.ALL`` when it declares nothing.

    Raises:
        TypeError: when ``reads`` is there but is not a ``Needs``.
    """
    reads = getattr(listener, "reads", Needs.ALL)
    if not isinstance(reads, Needs):
        raise TypeError(
            f"{type(listener).__name__}.reads must be a marlspec Needs flag (e.g. "
            f"Needs.OBSERVATIONS | Needs.INFOS), got {type(reads).__name__}"
        )
    return reads


class _NotCaptured:
    """The value of a record field nobody declared: any use of it raises."""

    __slots__ = ()

    def _refuse(self, *_args: object, **_kwargs: object) -> NoReturn:
        raise NotCapturedError(
            "this record field was not captured: no listener declared it in its `reads` "
            "(add the Needs flag for it, e.g. reads = Needs.OBSERVATIONS | Needs.STATE, or "
            "remove `reads` to get the full record)"
        )

    def __getattr__(self, name: str) -> NoReturn:
        self._refuse()

    __getitem__ = _refuse
    __iter__ = _refuse
    __len__ = _refuse
    __contains__ = _refuse
    __bool__ = _refuse
    __array__ = _refuse
    __float__ = _refuse
    __int__ = _refuse

    def __repr__(self) -> str:
        return "NOT_CAPTURED"

    def __reduce__(self) -> str:
        return "NOT_CAPTURED"

    def __copy__(self) -> _NotCaptured:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> _NotCaptured:
        return self


NOT_CAPTURED: Any = _NotCaptured()
"""The one placeholder for a part no listener declared (typed ``Any``: it stands in a field of
any type). It equals only itself, pickles to itself, and raises ``NotCapturedError`` when used."""
