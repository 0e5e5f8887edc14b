"""The ``process`` placement: QMIX's updates in a learner process of their own.

Why a process: the ``async`` learner thread shares the interpreter lock with acting, and the
Python-level part of an update (the unrolled GRU loop, autograd's and the optimiser's
bookkeeping, collation) keeps it for up to a switch interval (5 ms) at a time, so an action can
wait that long however cheap it is. A process has its own interpreter lock; acting and learning
then share only the cores.

How it is wired (all started at the first requested update, all gone after :meth:`close`):

* the learner process, ``python -m marlspec.agents.qmix_process``, started with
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
import pickle
import queue
import signal
import subprocess
import sys
import threading
import time
import traceback
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

import numpy as np

from .qmix_buffer import Episode, EpisodeBuffer
from .qmix_config import QMIXConfig
from .qmix_errors import LearnerDied, LearnerFailed, TorchUnavailable
from .qmix_shared import DONE, DROPPED, RUNNING, Layout, SharedActingParams
from .qmix_update import QMIXUpdater

try:
    import torch
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

__all__ = ["LearnerStart", "ProcessLearner"]

_JOIN_S = 10.0
"""How long :meth:`ProcessLearner.close` waits for the process to exit once told to."""


@dataclass(frozen=True)
class LearnerStart:
    """What the learner process is started from (a snapshot of the agent's learning side)."""

    updater_class: type[QMIXUpdater]
    config: QMIXConfig
    dims: tuple[int, int, int]
    """``input_dim``, ``n_agents``, ``n_actions``."""
    state_dim: int | None
    device: str
    learning_state: dict[str, Any]
    episodes: tuple[Episode, ...]
    layout: Layout
    threads: int
    seed: int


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
                _send(self.jobs, message)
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
        command = [sys.executable, "-m", "marlspec.agents.qmix_process"]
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
                kind, payload = _recv(handle.replies)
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
                kind, payload = _recv(handle.replies)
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


def _send(conn: Connection, message: object) -> None:
    # plain pickle: multiprocessing's own pickler would hand torch tensors over as shared
    # storage through a resource-sharer server this process pair does not have
    conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))


def _recv(conn: Connection) -> Any:
    return pickle.loads(conn.recv_bytes())  # noqa: S301 - our own learner process's pipe


def _pipe() -> tuple[Connection, Connection]:
    r, w = os.pipe()
    return Connection(r, writable=False), Connection(w, readable=False)


def _exit_code(proc: subprocess.Popen[bytes]) -> int | None:
    try:
        return proc.wait(_JOIN_S)
    except subprocess.TimeoutExpired:
        return None


# -- the learner process ------------------------------------------------------------------


def _report(replies: Connection, err: BaseException) -> None:
    text = "".join(traceback.format_exception(err))
    try:
        _send(replies, ("error", err))
    except Exception:  # an exception that does not pickle: send its text
        _send(replies, ("error", RuntimeError(f"{type(err).__name__}: {err}\n{text}")))


def _warm_up() -> None:
    """One tiny update, so that what torch imports and initialises on first use (the
    optimiser's dynamo hooks, autograd's engine: seconds here) is done before ``ready``."""
    net = torch.nn.Sequential(torch.nn.Linear(4, 4), torch.nn.ReLU(), torch.nn.Linear(4, 1))
    cell = torch.nn.GRUCell(4, 4)
    params = [*net.parameters(), *cell.parameters()]
    optimiser = torch.optim.RMSprop(params, lr=1e-3)
    loss = net(cell(torch.ones(2, 4), torch.zeros(2, 4))).pow(2).sum()
    optimiser.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, 1.0)
    optimiser.step()


def serve(jobs: Connection, replies: Connection, fd: int, nice: int = 0) -> int:
    """The learner process's loop: updates on request until ``close`` or the end of input."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the agent's to handle
    try:
        if nice:
            os.nice(nice)
        _warm_up()
        _send(replies, ("ready", None))  # torch is imported and warm
        try:
            kind, info = _recv(jobs)
        except EOFError:
            return 0  # the agent is gone
        if kind != "start":
            return 0  # closed before it learned anything
        start: LearnerStart = info
        torch.set_num_threads(start.threads)
        updater = start.updater_class(start.config, *start.dims, start.device)
        updater.load_learning_state(start.learning_state, start.state_dim)
        shared = SharedActingParams.attach(fd, start.layout)
        buffer = EpisodeBuffer(start.config.buffer_size)
        for episode in start.episodes:
            buffer.add(episode)
        rng = np.random.default_rng([start.seed, 3])
        while True:
            try:
                messages = [_recv(jobs)]
                while jobs.poll():
                    messages.append(_recv(jobs))
            except EOFError:
                return 0  # the agent is gone
            requests, reply_state, closing = [], False, False
            for kind, payload in messages:
                if kind == "episode":
                    buffer.add(payload)
                elif kind == "update":
                    requests.append(int(payload))
                elif kind == "fetch":
                    reply_state = True
                elif kind == "close":
                    closing = True
            if requests:
                shared.header[DROPPED] += len(requests) - 1
                shared.header[RUNNING] = 1
                started = time.perf_counter()
                updater.update(buffer.sample(rng, start.config.batch_size), requests[-1])
                shared.publish(updater.agent_net)
                seconds = time.perf_counter() - started
                shared.header[RUNNING] = 0
                shared.header[DONE] += 1
                _send(replies, ("progress", seconds))
            if reply_state or closing:
                _send(replies, ("state", updater.learning_state()))
            if closing:
                return 0
    except BaseException as err:
        _report(replies, err)
        return 1


def main(argv: list[str]) -> int:
    """``python -m marlspec.agents.qmix_process JOBS_FD REPLIES_FD SHARED_FD NICE``."""
    jobs_fd, replies_fd, shared_fd, nice = (int(a) for a in argv)
    jobs = Connection(jobs_fd, writable=False)
    replies = Connection(replies_fd, readable=False)
    try:
        return serve(jobs, replies, shared_fd, nice)
    except BrokenPipeError:
        return 0  # the agent went while we were replying


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
