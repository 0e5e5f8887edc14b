"""The caller's interrupts in the checker's process: they stop a check, never pass it.

No user code runs in the process that checks (the env and the agent run in children), so an
exception there that is not an ``Exception`` (a signal handler's ``SystemExit``,
pytest-timeout's ``Failed``, a ``KeyboardInterrupt``) is the caller's. Three things stood in
its way: the trainer takes it for the failure of the step it interrupted (:func:`raise_interrupt`
raises it from the run's summary), Hypothesis takes a ``SystemExit`` or a ``Failed`` raised in a
test for a failing example, replays it and finds it flaky (:func:`carried` takes it past
Hypothesis as :class:`CallerInterrupt`), and one that comes while a garbage collection callback
or a ``__del__`` runs cannot be raised at all (:func:`kept_interrupts`).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from marlspec.trainer.summary import RunSummary

__all__ = ["CallerInterrupt", "carried", "kept_interrupts", "raise_interrupt"]

T = TypeVar("T")


class CallerInterrupt(BaseException):
    """Carries the caller's interrupt past Hypothesis (which lets a ``KeyboardInterrupt``
    through, and this): the search catches it around Hypothesis and raises ``error``."""

    def __init__(self, error: BaseException) -> None:
        super().__init__(repr(error))
        self.error = error


def carried(call: Callable[..., T], *args: Any, passing: tuple[type[BaseException], ...] = ()) -> T:
    """``call(*args)``, an exception that is neither an ``Exception`` (an env's, reported by the
    run), nor a ``KeyboardInterrupt``, nor one of ``passing`` (the search's own, Hypothesis's
    ``StopTest``) raised as :class:`CallerInterrupt`."""
    let_through: tuple[type[BaseException], ...] = (Exception, KeyboardInterrupt, *passing)
    try:
        return call(*args)
    except BaseException as err:
        if isinstance(err, let_through):
            raise
        raise CallerInterrupt(err) from None


@contextlib.contextmanager
def kept_interrupts() -> Iterator[None]:
    """Raise, once the block is done, the caller's interrupt that Python could not raise.

    A signal handler's exception that comes while a garbage collection callback (Hypothesis
    keeps one) or a ``__del__`` runs is "unraisable": Python prints it and goes on, and a
    pytest-timeout that fired there let a check go on and pass. Every unraisable exception that
    is not an ``Exception`` seen while the block runs is kept (and still handed to the hook that
    was there), and the first is raised when the block ends without an exception of its own.
    """
    kept: list[BaseException] = []
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        error = getattr(unraisable, "exc_value", None)
        if isinstance(error, BaseException) and not isinstance(error, Exception):
            kept.append(error)
        previous(unraisable)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        if sys.unraisablehook is hook:
            sys.unraisablehook = previous
    if kept:  # its traceback is of the callback it came in (pytest could not render one)
        raise kept[0].with_traceback(None) from None


def raise_interrupt(summary: RunSummary) -> None:
    """Raise the first exception of a run in the checker's process that is not an
    ``Exception`` (a signal handler's ``SystemExit``, pytest-timeout's failure, a
    ``KeyboardInterrupt``): no user code runs here (the env runs in its child, where its own
    ``SystemExit`` is a crash the parent sees as ``EnvCrashed``), so it is the caller's
    interrupt; the check must stop with it, not go on and pass what it cut short.
    """
    for error in (*(info.error for info in summary.exceptions), *summary.unreported):
        if not isinstance(error, Exception):
            raise error
