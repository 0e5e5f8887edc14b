"""The listener side of the event stream: an optional-method base class.

Subclass :class:`Callback` and override only the hooks you need. The dispatcher calls a hook
only when a listener overrides it, so unused hooks cost nothing; return values are ignored.
Objects that do not subclass ``Callback`` (duck-typed agents) are called for every hook method
they define.

A listener may declare what it reads (``reads = Needs.OBSERVATIONS``, see
:class:`~marlspec.contracts.Needs`); :func:`needs_handed` is what the trainer captures for it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from marlspec.contracts.events import Event
from marlspec.contracts.needs import Needs, needs_of

if TYPE_CHECKING:
    from marlspec.contracts.records import (
        EpisodeEnd,
        EpisodeStart,
        ExceptionInfo,
        Flush,
        ResetData,
        StepData,
        StepStart,
        TrainEnd,
        TrainStart,
    )

__all__ = ["HOOK_NAMES", "Callback", "hook_of", "needs_handed"]

HOOK_NAMES: tuple[str, ...] = tuple(e.value for e in Event)
"""The hook method names, one per event."""


class Callback:
    """Base class for listeners of the trainer's events. Every hook is optional.

    ``reads`` says which optional record parts the listener reads; the default, ``Needs.ALL``,
    is the full record. Declare less (a class attribute) and the trainer captures less.
    """

    reads: Needs = Needs.ALL

    def on_train_start(self, data: TrainStart) -> None:
        """The run begins."""

    def on_episode_start(self, data: EpisodeStart) -> None:
        """An episode begins; the env is reset next."""

    def on_reset(self, data: ResetData) -> None:
        """The env was reset; ``data`` has every live agent's initial observation."""

    def before_step(self, data: StepStart) -> None:
        """A step begins; actions are requested next."""

    def after_step(self, data: StepData) -> None:
        """A complete transition is available. Learning reacts here."""

    def on_episode_end(self, data: EpisodeEnd) -> None:
        """The episode ended (``data.reason`` says why)."""

    def on_flush(self, data: Flush) -> None:
        """Finish buffered work for the episode before returning (a barrier)."""

    def on_train_end(self, data: TrainEnd) -> None:
        """The run ended; emitted exactly once after ``on_train_start``."""

    def on_exception(self, data: ExceptionInfo) -> None:
        """An exception arose; ``data`` has its phase, source and indices."""


def hook_of(listener: object, event: Event) -> object | None:
    """The bound hook ``listener`` has for ``event``, or ``None`` if it does not listen to it.

    For a ``Callback`` subclass only overridden hooks count.
    """
    name = event.value
    if isinstance(listener, Callback):
        if getattr(type(listener), name) is getattr(Callback, name):
            return None
        bound: object = getattr(listener, name)
        return bound
    method = getattr(listener, name, None)
    return method if callable(method) else None


_HANDED: dict[Event, Needs] = {
    Event.RESET: Needs.ALL,
    Event.BEFORE_STEP: Needs.OBSERVATIONS | Needs.INFOS,
    Event.AFTER_STEP: Needs.ALL,
}
"""The optional parts each record-carrying event hands its listeners (the other events carry
none). ``get_action`` is handed observations and infos (an ``ActionRequest``)."""

ACTION_REQUEST_PARTS = Needs.OBSERVATIONS | Needs.INFOS
"""The optional parts an ``ActionRequest`` carries."""


def needs_handed(listener: object, *, acts: bool = False) -> Needs:
    """What the trainer must capture for ``listener``: what it reads of what its hooks (and, when
    ``acts``, its ``get_action``) are handed. A listener of no record-carrying event needs nothing.

    Raises:
        TypeError: when ``listener.reads`` is not a ``Needs``.
    """
    reads = needs_of(listener)
    handed = ACTION_REQUEST_PARTS if acts else Needs.NONE
    for event, parts in _HANDED.items():
        if hook_of(listener, event) is not None:
            handed |= parts
    return reads & handed
