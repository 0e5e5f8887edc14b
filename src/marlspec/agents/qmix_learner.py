"""Where QMIX's updates run: inline, on a background thread, or on a thread with deterministic
publication. One switch (:class:`Placement`); the agent is the same otherwise.

* ``sequential``: :meth:`Learner.submit` runs the update at once, on the caller's thread (the
  acting thread: the update blocks the next action), and publishes the new parameters.
* ``async``: the update runs on a learner thread; acting goes on with the published parameters
  and picks up each update's result as soon as it is published (:class:`ActingParams`, a
  double buffer with a version counter). At most one update waits while one runs: a newer
  request replaces a waiting one (counted in ``dropped``), so the learner never falls behind.
* ``sync``: the updates run on the learner thread, every one of them, in order; their result is
  published only at the barrier (``on_flush``). Acting does not wait for learning, and the
  actions do not depend on how far the thread has got: same seed, same parameters, same actions.
* ``process``: as ``async``, in a learner process of its own (``marlspec.agents.qmix_process``),
  so the update's Python-level work never holds the acting thread's interpreter lock.

The learner thread caps its intra-op threads (``torch.set_num_threads`` is per thread here) so
acting keeps a core on a small machine; on CUDA it runs the update on its own stream.
"""

from __future__ import annotations

import collections
import copy
import enum
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Generic, TypeVar

import numpy as np

from .qmix_errors import LearnerFailed, TorchUnavailable
from .qmix_nets import acting_copy

try:
    import torch
    from torch import nn
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

__all__ = ["ActingParams", "Learner", "Placement", "torch_threads"]

Job = TypeVar("Job")


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Cap torch's intra-op threads for the calling thread, restoring the caller's setting.

    Measured on a loaded 2-core machine: a small update takes ~15x longer with 2 OpenMP threads
    than with 1 when other processes hold the cores.
    """
    saved = torch.get_num_threads()
    if saved == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(saved)


class Placement(enum.StrEnum):
    """Where the updates run (see the module docstring)."""

    SEQUENTIAL = "sequential"
    ASYNC = "async"
    SYNC = "sync"
    PROCESS = "process"


class ActingParams:
    """The parameters acting reads: two NumPy copies of the agent network's parameters and a
    version counter.

    :meth:`publish` copies new parameters into the back copy (no lock: nothing reads it), then
    swaps front and back under the lock; :meth:`reading` holds the lock for one forward pass on
    the front copy. So acting waits at most for a pointer swap, and never sees half a copy.
    """

    def __init__(self, net: nn.Module) -> None:
        self._copies = [acting_copy(net), acting_copy(net)]
        self._front = 0
        self._lock = threading.Lock()
        self.version = 0
        """How many times parameters were published."""

    def publish(self, source: nn.Module) -> None:
        """Make ``source``'s parameters the ones acting reads."""
        acting_copy(source, into=self._copies[1 - self._front])
        with self._lock:
            self._front = 1 - self._front
            self.version += 1

    @contextmanager
    def reading(self) -> Iterator[dict[str, np.ndarray]]:
        """The front copy, held for one forward pass."""
        with self._lock:
            yield self._copies[self._front]

    def state(self) -> dict[str, np.ndarray]:
        """A copy of the front parameters."""
        with self.reading() as params:
            return copy.deepcopy(params)

    def load(self, state: dict[str, np.ndarray], version: int) -> None:
        """Acting reads ``state`` from now on."""
        with self._lock:
            for params in self._copies:
                for name, array in state.items():
                    np.copyto(params[name], array)
            self.version = version


class Learner(Generic[Job]):
    """Runs ``update(job)`` where the placement says, and ``publish()`` when its result may
    reach acting.

    Args:
        placement: where the updates run.
        update: one learning update on the learner's own networks.
        publish: copy the learner's networks to what acting reads.
        threads: the learner thread's cap on torch's intra-op threads.
        cuda: run the update on its own CUDA stream (only when the networks are on a GPU).
    """

    def __init__(
        self,
        placement: Placement,
        update: Callable[[Job], None],
        publish: Callable[[], None],
        threads: int,
        cuda: bool = False,
    ) -> None:
        self.placement = placement
        self._update, self._publish = update, publish
        self._threads, self._cuda = threads, cuda
        self._jobs: collections.deque[Job] = collections.deque()
        self._running = False
        self._closing = False
        self._error: BaseException | None = None
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        self.done = 0
        """Updates completed."""
        self._published = 0
        self._seconds: list[float] = []
        self.dropped = 0
        """Requests replaced by a newer one before they ran (``async`` only)."""

    # -- the acting thread's side ----------------------------------------------------------

    def submit(self, job: Job) -> None:
        """Request one update on ``job``.

        Raises:
            LearnerFailed: the learner thread raised (on this or an earlier update).
        """
        self.check()
        if self.placement is Placement.SEQUENTIAL:
            with torch_threads(self._threads):
                self._timed(job)
            self.done += 1
            self._publish()
            return
        with self._cond:
            if self.placement is Placement.ASYNC and self._jobs:
                self._jobs.clear()  # the learner is behind: keep only the newest request
                self.dropped += 1
            self._jobs.append(job)
            self._cond.notify_all()
        self._start()

    def wait(self) -> None:
        """Wait until every requested update has run.

        Raises:
            LearnerFailed: the learner thread raised.
        """
        with self._cond:
            self._cond.wait_for(lambda: self._error is not None or not self._busy())
        self.check()

    def barrier(self) -> None:
        """:meth:`wait`, then in ``sync`` mode publish the updates' result (``on_flush``).

        Raises:
            LearnerFailed: the learner thread raised.
        """
        self.wait()
        if self.placement is Placement.SYNC and self._published != self.done:
            self._publish()
            self._published = self.done

    def update_times(self) -> list[float]:
        """Wall time of each completed update, in order (safe while the thread runs)."""
        with self._cond:
            return list(self._seconds)

    def pending(self) -> int:
        """Updates requested and not yet done (queued or running)."""
        with self._cond:
            return len(self._jobs) + int(self._running)

    @property
    def running(self) -> bool:
        """Whether an update is in progress now."""
        return self._running

    def check(self) -> None:
        """Raise the learner thread's exception, if it raised one."""
        error = self._error
        if error is not None:
            raise LearnerFailed(error) from error

    def close(self) -> None:
        """Let the thread finish the requested updates, then join it.

        Raises:
            LearnerFailed: the learner thread raised.
        """
        thread = self._thread
        if thread is not None:
            with self._cond:
                self._closing = True
                self._cond.notify_all()
            thread.join()
            self._thread = None
            self._closing = False
        self.check()

    # -- the learner thread ----------------------------------------------------------------

    def _timed(self, job: Job) -> None:
        started = time.perf_counter()
        self._update(job)
        with self._cond:
            self._seconds.append(time.perf_counter() - started)

    def _busy(self) -> bool:
        return bool(self._jobs) or self._running

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="qmix-learner", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        torch.set_num_threads(self._threads)
        stream = (
            torch.cuda.Stream()  # type: ignore[no-untyped-call]
            if self._cuda and torch.cuda.is_available()
            else None
        )
        while True:
            with self._cond:
                self._cond.wait_for(lambda: bool(self._jobs) or self._closing)
                if not self._jobs:
                    return
                job = self._jobs.popleft()
                self._running = True
            try:
                if stream is not None:  # pragma: no cover - no GPU on the CI machines
                    with torch.cuda.stream(stream):
                        self._timed(job)
                    stream.synchronize()
                else:
                    self._timed(job)
                if self.placement is Placement.ASYNC:
                    self._publish()
            except BaseException as err:  # surfaced on the acting thread by check()
                with self._cond:
                    self._error, self._running = err, False
                    self._jobs.clear()
                    self._cond.notify_all()
                return
            with self._cond:
                self._running = False
                self.done += 1
                self._cond.notify_all()
