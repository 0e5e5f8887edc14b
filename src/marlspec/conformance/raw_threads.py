"""Threads started with ``_thread`` (not ``threading``), seen for AG-6 in the agent's child.

``threading.enumerate()`` lists only ``threading.Thread`` objects. A thread started with
``_thread.start_new_thread`` shows in ``sys._current_frames()`` only while it runs Python code:
not in the moment between its start and its first frame, and never while it runs C code alone
(``_thread.start_new_thread(lock.acquire, ())``). :func:`watch` replaces ``_thread``'s two
starting functions in the agent's child, before the agent is imported, with one that runs the
thread's function inside a frame of ours and keeps its ident from the start until the function
returns; :func:`unnamed_threads` adds those idents to what the frames show (a thread started
through a reference to the original taken before, such as ``threading``'s own).
"""

from __future__ import annotations

import _thread
import sys
import threading
from collections.abc import Callable
from typing import Any

__all__ = ["unnamed_threads", "watch"]

_RUNNING: set[int] = set()
"""Idents of the threads started through :func:`watch`'s starter whose function has not
returned (set updates are atomic under the GIL)."""

_ORIGINAL: Callable[..., int] = _thread.start_new_thread


def _framed(function: Callable[..., Any], args: tuple[Any, ...], kwargs: Any, gate: Any) -> None:
    """The started thread: waits until its starter has its ident kept, then runs ``function``;
    the ident is dropped when it returns or raises (``_thread`` reports the exception as it
    always does)."""
    try:
        with gate:  # released by the starter once the ident is in _RUNNING
            pass
        function(*args, **kwargs)
    finally:
        _RUNNING.discard(_thread.get_ident())


def _start(function: Callable[..., Any], args: tuple[Any, ...], kwargs: Any = None) -> int:
    """``_thread.start_new_thread`` with the thread's ident kept while it runs (same checks of
    its arguments, same return value)."""
    if not callable(function):
        raise TypeError("first arg must be callable")
    if not isinstance(args, tuple):
        raise TypeError("2nd arg must be a tuple")
    if kwargs is not None and not isinstance(kwargs, dict):
        raise TypeError("optional 3rd arg must be a dictionary")
    gate = _thread.allocate_lock()
    gate.acquire()
    try:
        ident = _ORIGINAL(_framed, (function, args, {} if kwargs is None else kwargs, gate))
        _RUNNING.add(ident)
    finally:
        gate.release()
    return ident


def watch() -> None:
    """Route ``_thread.start_new_thread`` (and its alias ``start_new``) through the starter
    that keeps idents. Called once in the agent's child, before the agent is imported."""
    _thread.start_new_thread = _start
    _thread.start_new = _start  # the alias 3.11 still has


def unnamed_threads() -> set[int]:
    """The idents of running Python threads ``threading`` does not list: those started with
    ``_thread`` (kept by :func:`watch`'s starter, or seen with a frame in
    ``sys._current_frames()``).

    Idents, not counts: a ``threading.Thread`` that is ending leaves ``threading``'s list a
    moment before the interpreter forgets it, so a count taken then is one too high, and a
    baseline taken then hid a thread started later (the fresh-clone CI showed it).
    """
    known = {t.ident for t in threading.enumerate()}
    return (set(sys._current_frames()) | _RUNNING) - known
