"""The ``process`` placement: QMIX's updates in a learner process of their own.

Why a process: the ``async`` learner thread shares the interpreter lock with acting, and the
Python-level part of an update (the unrolled GRU loop, autograd's and the optimiser's
bookkeeping, collation) keeps it for up to a switch interval (5 ms) at a time, so an action can
wait that long however cheap it is. A process has its own interpreter lock; acting and learning
then share only the cores.

How it is wired (all started at the first requested update, all gone after :meth:`close`):

* the learner process, ``python -m marlspec.agents.qmix_serve``, started with
  :class:`subprocess.Popen` (not :mod:`multiprocessing`: no main-module re-import, no resource
  tracker process left behind); it ignores SIGINT (Ctrl-C stops the agent, which stops it);
* a pipe to it, written by a sender thread (so a large episode never blocks acting while the
  learner is mid-update): the initial state (networks, optimiser, the stored episodes), then
  each finished episode once, update requests, and ``fetch`` / ``close``;
* a pipe back: a message after every update (its wall time), the learning state on ``fetch`` and
  ``close``, and the learner's exception if it raised;
* the acting parameters in shared memory (:class:`~.qmix_shared.SharedActingParams`), which the
  learner process publishes into after every update, with its counters in the header.

The learner samples its batches from its own copy of the buffer (episodes cross once, not once
per update). Like ``async``, at most one request waits while one runs: requests that queued up
during an update collapse into one (the others counted in ``dropped``), and requests made while
the learner process is still starting (importing torch: seconds) are dropped too, so neither
acting nor ``on_flush`` ever waits for the start-up. A learner process that
dies (killed, ``os._exit``, a crash in native code) closes its end of the pipe; the agent sees the
end of file and raises :class:`~.qmix_errors.LearnerFailed` on the acting thread, never hangs. A
learner process whose agent dies sees the end of its input and exits.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import weakref
from collections.abc import Callable
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from .qmix_buffer import Episode
from .qmix_errors import LearnerDied, LearnerFailed
from .qmix_serve import LearnerStart, recv, send
from .qmix_shared import DONE, DROPPED, RUNNING, SharedActingParams

__all__ = ["ProcessLearner"]

_JOIN_S = 10.0
"""How long :meth:`ProcessLearner.close` waits for the process to exit once told to."""


class _Handle:
    """What must not outlive the agent: the process, the pipes and the sender thread."""

    def __init__(
        self, proc: subprocess.Popen[bytes], jobs: Connection, replies: Connection
    ) -> None:
        self.proc, self.jobs, self.replies = proc, jobs, replies
        self.outbox: queue.SimpleQueue[tuple[str, Any] | None] = queue.SimpleQueue()
        self.send_error: BaseException | None = None
        self.sender = threading.Thread(target=self._send, name="qmix-learner-sender", daemon=True)
        self.sender.start()

    def _send(self) -> None:
        while (message := self.outbox.get()) is not None:
            try:
                send(self.jobs, message)
            except OSError:
                return  # the learner process is gone: the replies pipe says how
            except BaseException as err:  # e.g. an episode that does not pickle
                self.send_error = err
                return

    def reap(self) -> None:
        """Stop the sender, close the pipes, and end the process (kill it after a grace)."""
        self.outbox.put(None)
        if self.proc.poll() is None:
            try:
                self.proc.wait(_JOIN_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.sender.join()
        for conn in (self.jobs, self.replies):
            conn.close()


def _kill(handle: _Handle) -> None:  # the agent went without close(): end the process now
    if handle.proc.poll() is None:
        handle.proc.kill()
        handle.proc.wait()
    handle.outbox.put(None)
    for conn in (handle.jobs, handle.replies):
        conn.close()


class ProcessLearner:
    """The ``process`` placement's learner, with :class:`~.qmix_learner.Learner`'s face.

    Args:
        shared: the shared acting parameters the learner process publishes into.
        start: the snapshot the learner process starts learning from (taken at the first
            update request after each launch).
        absorb: loads a learning state fetched back from the process into the agent.
        nice: how much the learner process lowers its priority (``QMIXConfig.learner_nice``).
    """

    def __init__(
        self,
        shared: Callable[[], SharedActingParams],
        start: Callable[[], LearnerStart],
        absorb: Callable[[dict[str, Any]], None],
        nice: int = 0,
    ) -> None:
        self._shared_of, self._start_info, self._absorb = shared, start, absorb
        self._nice = nice
        self._handle: _Handle | None = None
        self._begun = False
        self._ready = False
        self._finalizer: weakref.finalize[Any, Any] | None = None
        self._shared: SharedActingParams | None = None
        self._submitted = 0
        self._early = 0  # requests dropped while the learner process was starting
        self._error: BaseException | None = None
        self._seconds: list[float] = []

    # -- counters (the learner process writes them into the shared header) -------------

    def _counter(self, slot: int) -> int:
        return 0 if self._shared is None else int(self._shared.header[slot])

    @property
    def done(self) -> int:
        """Updates completed."""
        return self._counter(DONE)

    @property
    def dropped(self) -> int:
        """Requests collapsed into a newer one before they ran, or made while the learner
        process was starting."""
        return self._counter(DROPPED) + self._early

    def _unserved(self) -> int:
        return self._submitted - self.done - self._counter(DROPPED)

    @property
    def running(self) -> bool:
        """Whether an update is in progress now."""
        return bool(self._counter(RUNNING)) and self._handle is not None

    @property
    def pid(self) -> int | None:
        """The learner process's id while it runs."""
        return None if self._handle is None else self._handle.proc.pid

    def update_times(self) -> list[float]:
        """Wall time of each completed update (as the learner process measured it)."""
        return list(self._seconds)

    def pending(self) -> int:
        """Updates requested and not yet done (queued, in flight or running)."""
        self._drain()
        return max(0, self._unserved())

    # -- the acting thread's side ---------------------------------------------------------

    def submit(self, episodes_seen: int) -> None:
        """Request one update (the learner samples the batch from its copy of the buffer).

        Raises:
            LearnerFailed: the learner process raised or died.
        """
        self.check()
        handle = self._handle or self.launch()
        if not self._ready:  # still importing torch: it cannot take work yet
            self._early += 1
            return
        if not self._begun:
            self._begun = True
            handle.outbox.put(("start", self._start_info()))
        self._submitted += 1
        handle.outbox.put(("update", episodes_seen))

    def add_episode(self, episode: Episode) -> None:
        """Hand a finished episode to the learner process (a later start sends it anyway)."""
        if self._handle is not None and self._begun:
            self._handle.outbox.put(("episode", episode))

    def check(self) -> None:
        """Raise the learner's failure, if there is one (cheap: one ``poll``)."""
        self._drain()
        error = self._error
        if error is not None:
            raise LearnerFailed(error) from error

    def wait(self) -> None:
        """Wait until every requested update has run.

        Raises:
            LearnerFailed: the learner process raised or died.
        """
        while True:
            self.check()
            handle = self._handle
            if handle is None or self._unserved() <= 0:
                return
            wait([handle.replies])  # a message after every update; end of file if it died

    def wait_ready(self) -> None:
        """Wait until the learner process has imported torch and can take work (requests made
        before are dropped: benchmarks and tests wait so that the first ones run; a training
        run needs not).

        Raises:
            LearnerFailed: the learner process failed to start.
        """
        while True:
            self.check()
            handle = self._handle
            if handle is None or self._ready:
                return
            wait([handle.replies])

    def barrier(self) -> None:
        """``on_flush``: :meth:`wait` (each update is published as soon as it is done)."""
        self.wait()

    def fetch(self) -> None:
        """Bring the learner process's learning state back into the agent (after waiting)."""
        self.wait()
        handle = self._handle
        if handle is not None and self._begun:
            handle.outbox.put(("fetch", None))
            self._absorb(self._until_state(handle))

    def close(self) -> None:
        """Let the requested updates finish, take the final learning state back, and end the
        process and the sender thread (AG-6).

        Raises:
            LearnerFailed: the learner process raised or died.
        """
        handle = self._handle
        if handle is not None:
            try:
                if self._error is None and self._begun:
                    self.wait()
                    handle.outbox.put(("close", None))
                    self._absorb(self._until_state(handle))
                elif handle.proc.poll() is None:
                    handle.proc.kill()  # it has learned nothing: no need to wait for its import
            finally:
                if self._handle is handle:
                    self._stop(handle)
        self.check()

    # -- plumbing -------------------------------------------------------------------------

    def launch(self) -> _Handle:
        """Start the learner process now (it imports torch while the first episode fills the
        buffer); it learns nothing until the first :meth:`submit` sends it the agent's state."""
        if self._handle is not None:
            return self._handle
        shared = self._shared = self._shared_of()
        jobs_r, jobs_w = _pipe()
        replies_r, replies_w = _pipe()
        package_root = str(Path(__file__).resolve().parents[2])
        env_path = [package_root, *(p for p in sys.path if p)]
        command = [sys.executable, "-m", "marlspec.agents.qmix_serve"]
        fds = (jobs_r.fileno(), replies_w.fileno(), shared.fd)
        proc = subprocess.Popen(  # noqa: S603 - our own interpreter and module
            [*command, *map(str, fds), str(self._nice)],
            pass_fds=fds,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,  # nothing the learner prints reaches a report stream
            env={**os.environ, "PYTHONPATH": os.pathsep.join(dict.fromkeys(env_path))},
        )
        jobs_r.close()
        replies_w.close()
        handle = _Handle(proc, jobs_w, replies_r)
        self._handle, self._begun, self._ready = handle, False, False
        self._finalizer = weakref.finalize(self, _kill, handle)
        return handle

    def _stop(self, handle: _Handle) -> None:
        if self._finalizer is not None:
            self._finalizer.detach()
        self._handle = self._finalizer = None
        handle.reap()

    def _drain(self) -> None:
        handle = self._handle
        if handle is None or self._error is not None:
            return
        try:
            while handle.replies.poll():
                kind, payload = recv(handle.replies)
                if kind == "progress":
                    self._seconds.append(float(payload))
                elif kind == "ready":
                    self._ready = True
                elif kind == "error":
                    self._fail(payload)
                    return
        except (EOFError, OSError):
            self._fail(LearnerDied(_exit_code(handle.proc)))
        except Exception as err:  # a reply that does not unpickle here
            self._fail(LearnerDied(None, f"its reply could not be read ({err!r})"))
        if self._error is None and handle.send_error is not None:
            self._fail(handle.send_error)

    def _until_state(self, handle: _Handle) -> dict[str, Any]:
        while True:
            try:
                kind, payload = recv(handle.replies)
            except (EOFError, OSError):
                self._fail(LearnerDied(_exit_code(handle.proc)))
                raise self._failure() from self._error
            if kind == "state":
                state: dict[str, Any] = payload
                return state
            if kind == "progress":
                self._seconds.append(float(payload))
            elif kind == "error":
                self._fail(payload)
                raise self._failure() from self._error

    def _failure(self) -> LearnerFailed:
        error = self._error or LearnerDied(None)
        return LearnerFailed(error)

    def _fail(self, error: BaseException) -> None:
        self._error = error
        handle = self._handle
        if handle is not None:
            if handle.proc.poll() is None:
                handle.proc.kill()
            self._stop(handle)


def _pipe() -> tuple[Connection, Connection]:
    r, w = os.pipe()
    return Connection(r, writable=False), Connection(w, readable=False)


def _exit_code(proc: subprocess.Popen[bytes]) -> int | None:
    try:
        return proc.wait(_JOIN_S)
    except subprocess.TimeoutExpired:
        return None
