"""The acting parameters of the ``process`` placement: a double buffer in shared memory.

One file (``/dev/shm`` when there is one, unlinked at once) holds a header of counters and two
copies of the agent network's parameters in the layout of :func:`~.qmix_nets.acting_copy`. The
learner process writes the back copy, then flips ``front`` and counts the version; acting reads
the front copy. A POSIX record lock per copy (``fcntl.lockf``; a system call, so also a memory
barrier) keeps the writer off a copy while acting reads it: acting takes its copy's lock shared
and checks that the copy is still the front, the writer takes the back copy's lock exclusive.
The writer only ever writes the copy acting is *not* told to read, so acting waits only if it
read ``front`` just before a flip and the next publication (an update later) began before it
took the lock: in practice never. Nothing here takes the interpreter lock of the other process.
"""

from __future__ import annotations

import mmap
import os
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .qmix_errors import TorchUnavailable
from .qmix_nets import acting_copy

if sys.platform != "win32":  # the ``process`` placement is POSIX only (QMIX says so first)
    import fcntl

try:
    from torch import nn
except ImportError as err:  # pragma: no cover - exercised in a subprocess without torch
    raise TorchUnavailable(str(err)) from err

__all__ = ["Layout", "SharedActingParams"]

_HEADER = 8  # int64 slots
FRONT, VERSION, RUNNING, DONE, DROPPED = range(5)


@dataclass(frozen=True)
class Layout:
    """Names and shapes of the acting copy, in order (what the learner process needs to map it)."""

    entries: tuple[tuple[str, tuple[int, ...]], ...]

    @property
    def size(self) -> int:
        """float32 values in one copy."""
        return sum(int(np.prod(shape)) for _, shape in self.entries)


class SharedActingParams:
    """:class:`~.qmix_learner.ActingParams` with its two copies in a shared file.

    Built by the agent from its network (:meth:`create`), mapped by the learner process from the
    file descriptor it inherits (:meth:`attach`). The header also carries the learner's
    counters (``running``, ``done``, ``dropped``), written by the learner process only.
    """

    def __init__(self, fd: int, layout: Layout, owner: bool) -> None:
        self.fd, self.layout, self._owner = fd, layout, owner
        self._copy_bytes = 4 * layout.size
        total = 8 * _HEADER + 2 * self._copy_bytes
        if owner:
            os.ftruncate(fd, total)
        self._map = mmap.mmap(fd, total)
        self.header = np.frombuffer(self._map, np.int64, _HEADER, 0)
        flat = np.frombuffer(self._map, np.float32, 2 * layout.size, 8 * _HEADER)
        self._copies = []
        for half in (flat[: layout.size], flat[layout.size :]):
            params, at = {}, 0
            for name, shape in layout.entries:
                n = int(np.prod(shape))
                params[name] = half[at : at + n].reshape(shape)
                at += n
            self._copies.append(params)

    @classmethod
    def create(cls, net: nn.Module) -> SharedActingParams:
        """A shared double buffer holding ``net``'s parameters (version 0)."""
        first = acting_copy(net)
        layout = Layout(tuple((name, tuple(a.shape)) for name, a in first.items()))
        shm = "/dev/shm"  # noqa: S108 - memory-backed; mkstemp makes a private, unique file
        where = shm if os.path.isdir(shm) else None
        fd, path = tempfile.mkstemp(prefix="marlspec-qmix-", dir=where)
        os.unlink(path)
        shared = cls(fd, layout, owner=True)
        for params in shared._copies:
            for name, array in first.items():
                np.copyto(params[name], array)
        return shared

    @classmethod
    def attach(cls, fd: int, layout: Layout) -> SharedActingParams:
        """Map the buffer created by another process (its file descriptor inherited)."""
        return cls(fd, layout, owner=False)

    def _lock(self, index: int, mode: int) -> None:
        fcntl.lockf(self.fd, mode, self._copy_bytes, 8 * _HEADER + index * self._copy_bytes)

    # -- the ActingParams face ------------------------------------------------------------

    @property
    def version(self) -> int:
        """How many times parameters were published."""
        return int(self.header[VERSION])

    def publish(self, source: nn.Module) -> None:
        """Make ``source``'s parameters the ones acting reads (the learner process's side)."""
        back = 1 - int(self.header[FRONT])
        self._lock(back, fcntl.LOCK_EX)
        try:
            acting_copy(source, into=self._copies[back])
        finally:
            self._lock(back, fcntl.LOCK_UN)
        self.header[FRONT] = back
        self.header[VERSION] += 1

    @contextmanager
    def reading(self) -> Iterator[dict[str, np.ndarray]]:
        """The front copy, held for one forward pass."""
        while True:
            front = int(self.header[FRONT])
            self._lock(front, fcntl.LOCK_SH)
            if int(self.header[FRONT]) == front:
                break
            self._lock(front, fcntl.LOCK_UN)  # flipped meanwhile: read the new front
        try:
            yield self._copies[front]
        finally:
            self._lock(front, fcntl.LOCK_UN)

    def state(self) -> dict[str, np.ndarray]:
        """A copy of the front parameters."""
        with self.reading() as params:
            return {name: array.copy() for name, array in params.items()}

    def load(self, state: dict[str, np.ndarray], version: int) -> None:
        """Acting reads ``state`` from now on (only while no learner process runs)."""
        for params in self._copies:
            for name, array in state.items():
                np.copyto(params[name], array)
        self.header[VERSION] = version

    def close(self) -> None:
        """Close the file (the mapping stays until the arrays are gone)."""
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
