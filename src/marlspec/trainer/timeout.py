"""Bounded env calls: a hung call becomes ``StepTimeout``, never a hang (clause TO-1)."""

from __future__ import annotations

import queue
import sys
import threading
import weakref
from collections.abc import Callable
from typing import Any, TypeVar

from marlspec.errors import StepTimeout, frame_site

__all__ = ["CallGuard"]

T = TypeVar("T")


class _Call:
    __slots__ = ("args", "done", "error", "fn", "result")

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.fn = fn
        self.args = args
        self.done = threading.Event()
        self.result: Any = None
        self.error: BaseException | None = None


def _serve(calls: queue.SimpleQueue[_Call | None]) -> None:
    while True:
        call = calls.get()
        if call is None:
            return
        try:
            call.result = call.fn(*call.args)
        except BaseException as err:  # handed back to the caller's thread
            call.error = err
        call.done.set()


def _where(thread: threading.Thread | None, frames: int = 3) -> str:
    """The innermost ``frames`` frames of ``thread`` (a stuck worker), for the timeout."""
    ident = thread.ident if thread is not None else None
    frame = sys._current_frames().get(ident) if ident is not None else None
    sites: list[str] = []
    while frame is not None and len(sites) < frames:
        sites.append(frame_site(frame.f_code.co_filename, frame.f_lineno, frame.f_code.co_name))
        frame = frame.f_back
    return " <- ".join(sites)


class CallGuard:
    """Runs calls on one worker thread and waits at most ``timeout`` seconds for each.

    With ``timeout=None`` calls run inline at no cost. A call that times out leaves its worker
    stuck; the guard abandons it (a daemon thread) and starts a new worker for the next call. The
    env that hung may be unusable: the trainer rebuilds it when it has a factory. The worker
    exits at :meth:`close`, or when the guard is garbage-collected unclosed.
    """

    __slots__ = ("__weakref__", "_calls", "_release", "_worker", "timeout")

    def __init__(self, timeout: float | None) -> None:
        if timeout is not None and not timeout > 0:
            raise ValueError(f"step_timeout must be a positive number of seconds, got {timeout!r}")
        self.timeout = timeout
        self._calls: queue.SimpleQueue[_Call | None] | None = None
        self._worker: threading.Thread | None = None
        self._release: Callable[[], Any] | None = None
        """Tells the worker to exit after its call, once: at a timeout, at ``close``, or when
        the guard is collected unclosed (a ``weakref.finalize``, so none accumulate)."""

    def call(self, name: str, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)``, bounded by the timeout.

        Raises:
            StepTimeout: when ``fn`` has not returned within the timeout.
        """
        if self.timeout is None:
            return fn(*args)
        if self._calls is None:
            self._calls = queue.SimpleQueue()
            self._worker = threading.Thread(
                target=_serve, args=(self._calls,), name="marlspec-env-call", daemon=True
            )
            self._worker.start()
            self._release = weakref.finalize(self, self._calls.put, None)
        call = _Call(fn, args)
        self._calls.put(call)
        if not call.done.wait(self.timeout):
            where = _where(self._worker)
            self._let_go()  # the stuck worker exits after its call, if it ever returns
            raise StepTimeout(name, self.timeout, where)
        if call.error is not None:
            raise call.error
        return call.result  # type: ignore[no-any-return]

    def _let_go(self) -> threading.Thread | None:
        """Tell the worker to exit and forget it; return it."""
        worker = self._worker
        if self._release is not None:
            self._release()
        self._calls = self._worker = self._release = None
        return worker

    def close(self) -> None:
        """Let the worker thread exit."""
        worker = self._let_go()
        if worker is not None:
            worker.join(timeout=1.0)
