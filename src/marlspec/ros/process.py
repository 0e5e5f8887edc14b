"""The sim as a child process, and ROS domain ids leased per process (no ROS imports).

:class:`SimProcess` starts ``python -m marlspec.ros.sim`` in a session of its own, waits
(bounded) for its ready line, and stops the whole process group on :meth:`SimProcess.stop`.
The child also watches its stdin: when the parent dies, even by SIGKILL, the pipe closes and the
sim exits, so it is never left behind.

:func:`lease_domain` picks a ROS domain id no other marlspec process on this machine holds (a
lock file per id), so concurrent test runs and embedded sims never hear each other. The lock is
held as long as anything may still speak on the domain: a child started on a leased domain
(:class:`ChildProcess`) inherits the lock's descriptor, so the id stays held until the lease is
released *and* every such child has exited (a sim or relay outliving its parent, even by a
moment, is never joined by the next holder); and an id given back is handed out again only when
no other is free for a few seconds (:data:`COOLDOWN`), while late participants of the last
holder leave the graph.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any, Self

from marlspec._clock import Clock, readable

from . import shm
from .errors import SimStartError
from .simconfig import SimConfig

__all__ = [
    "ChildProcess",
    "DomainLease",
    "SimProcess",
    "StopRequest",
    "lease_domain",
    "ros_environment",
    "watch_stdin",
]

_DOMAINS = range(1, 102)
"""Domain ids safe on Linux (0 is the default everyone else uses)."""
COOLDOWN = 5.0
"""Seconds after its release during which an id is handed out only if no other is free."""

_held: dict[int, list[IO[bytes]]] = {}
"""The lock files of the leases this process holds, by domain id (children inherit them; one
id may be held in two lock directories)."""
_held_lock = threading.Lock()


class DomainLease:
    """A ROS domain id held by this process until :meth:`release` (or exit), and by the
    children started on it until they exit."""

    def __init__(self, domain_id: int, handle: IO[bytes] | None) -> None:
        self.domain_id = domain_id
        self._handle = handle
        if handle is not None:
            with _held_lock:
                _held.setdefault(domain_id, []).append(handle)

    def release(self) -> None:
        """Give the id back (idempotent); it stays held while a child started on it runs."""
        handle, self._handle = self._handle, None
        if handle is None:
            return
        with _held_lock:
            handles = _held.get(self.domain_id, [])
            if handle in handles:
                handles.remove(handle)
            if not handles:
                _held.pop(self.domain_id, None)
        with contextlib.suppress(OSError):  # the release time, for the next lease's cooldown
            if os.fstat(handle.fileno()).st_size == 0:
                os.write(handle.fileno(), b"r")  # marks the file as released once
            os.utime(handle.fileno())
        handle.close()

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"DomainLease({self.domain_id})"


def lease_domain(lock_dir: str | Path | None = None) -> DomainLease:
    """A free ROS domain id in 1..101, held through a lock file.

    Raises:
        SimStartError: when every id is held.
    """
    root = Path(lock_dir or Path(tempfile.gettempdir()) / "marlspec-ros-domains")
    root.mkdir(parents=True, exist_ok=True)
    start = os.getpid() % len(_DOMAINS)
    now = time.time()
    cooling: list[tuple[float, int]] = []  # (released at, id): free, but given back just now
    for offset in range(len(_DOMAINS)):
        domain = _DOMAINS[(start + offset) % len(_DOMAINS)]
        handle = _lock(root, domain)
        if handle is None:
            continue
        stat = os.fstat(handle.fileno())
        if stat.st_size > 0 and now - stat.st_mtime < COOLDOWN:
            handle.close()
            cooling.append((stat.st_mtime, domain))
            continue
        return DomainLease(domain, handle)
    for _, domain in sorted(cooling):  # none free for longer: the one given back first
        handle = _lock(root, domain)
        if handle is not None:
            return DomainLease(domain, handle)
    raise SimStartError(f"every ROS domain id in 1..101 is held by another process ({root})")


def _lock(root: Path, domain: int) -> IO[bytes] | None:
    """The lock file of ``domain``, locked by this call; ``None`` when another holder has it."""
    handle = (root / f"{domain}.lock").open("ab")
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def _held_fds(domain_id: int) -> tuple[int, ...]:
    """The descriptors of this process's leases of ``domain_id``, for a child started on it."""
    with _held_lock:
        return tuple(h.fileno() for h in _held.get(domain_id, ()) if not h.closed)


def ros_environment(domain_id: int, *, localhost: bool = True) -> dict[str, str]:
    """``os.environ`` with ``ROS_DOMAIN_ID`` set (and discovery kept on this host)."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    if localhost:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return env


def _read_until_closed(stop: threading.Event) -> None:
    try:
        fd = sys.stdin.fileno()
        while os.read(fd, 4096):
            pass
    except (OSError, ValueError):
        pass
    stop.set()


def watch_stdin(stop: threading.Event, name: str) -> threading.Thread:
    """Set ``stop`` when the parent closes this process's stdin (it exited, even by SIGKILL).

    The child side of :class:`ChildProcess`: a daemon thread blocked in ``os.read`` on the
    descriptor, never in ``sys.stdin.buffer.read``: that holds the buffered reader's lock while
    it waits, and an interpreter that exits meanwhile (a relay giving up on its topics, a sim
    stopped by SIGTERM) dies in its finalization with "Fatal Python error: _enter_buffered_busy:
    could not acquire lock for <_io.BufferedReader name='<stdin>'>" -- SIGABRT, exit -6, its
    real exit status and message lost (docs/ros2.md, "The relay's SIGABRT at start-up").
    """
    thread = threading.Thread(target=_read_until_closed, args=(stop,), name=name, daemon=True)
    thread.start()
    return thread


class StopRequest:
    """Why a child's ``serve`` loop (the relay's, the sim's) stops: its stdin closed
    (:attr:`closed`, set by the :func:`watch_stdin` thread) or a signal came (:attr:`caught`,
    noted by :meth:`on_signal`, the SIGINT and SIGTERM handler).

    The handler takes no lock: it only appends to a list. A handler runs in the main thread
    between two bytecodes, and one that set an Event the main thread was waiting on could run
    while the main thread held that Event's own lock (inside ``wait``, just woken by the stdin
    watcher's ``set``): it then waited on itself for ever, every later SIGTERM ran it again,
    and only the SIGKILL 3 s later ended the relay, before it said its final counts (the parent
    read a count from the start of the run as the relay's last word).
    """

    def __init__(self) -> None:
        self.closed = threading.Event()
        self.caught: list[int] = []

    def on_signal(self, signum: int, frame: object) -> None:
        """The SIGINT and SIGTERM handler."""
        self.caught.append(signum)

    def is_set(self) -> bool:
        """Whether the loop is to stop."""
        return self.closed.is_set() or bool(self.caught)

    def wait(self, timeout: float) -> bool:
        """Wait until stdin closes or ``timeout`` passes; whether the loop is to stop."""
        self.closed.wait(timeout)
        return self.is_set()


class ChildProcess:
    """A marlspec node running as a child process in a session of its own.

    Args:
        domain_id: its ROS domain.
        ready_timeout: bound of the wait for the ready line, s.
        localhost: keep discovery on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
        launcher: a command the child's command line is handed to, which must ``exec`` it
            (so the child keeps the launcher's process id): ``("ip", "netns", "exec", NAME)``
            runs it in a network namespace (another "host", docs/ros2.md).
        environment: variables set in the child's environment on top of this process's (after
            ``ROS_DOMAIN_ID`` and the discovery range, so they win): ``ROS_STATIC_PEERS``,
            ``FASTDDS_BUILTIN_TRANSPORTS``, ...
    """

    def __init__(
        self,
        *,
        domain_id: int,
        ready_timeout: float = 30.0,
        localhost: bool = True,
        launcher: Sequence[str] = (),
        environment: Mapping[str, str] | None = None,
    ) -> None:
        self.domain_id = domain_id
        self.ready_timeout = ready_timeout
        self.localhost = localhost
        self.launcher = tuple(launcher)
        self.environment = dict(environment or {})
        self._proc: subprocess.Popen[bytes] | None = None
        self._stderr: IO[bytes] | None = None
        self._segments: frozenset[str] = frozenset()  # Fast DDS's, before the child started

    _ready_line = b"marlspec-sim ready"
    """What the child's first stdout line starts with once it is ready."""
    _what = "the sim"

    def _command(self) -> list[str]:
        """The child's command line (without ``--announce --watch-stdin``)."""
        raise NotImplementedError

    @property
    def pid(self) -> int:
        """The child's process id (also its process group id)."""
        if self._proc is None:
            raise RuntimeError(f"{self._what} was not started")
        return self._proc.pid

    def start(self) -> Self:
        """Start the child and wait until it reports ready.

        Raises:
            SimStartError: when it exits first or does not report ready in time (the child is
                stopped before raising).
        """
        if self._proc is not None:
            raise RuntimeError(f"{self._what} was already started")
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 - kept open while the child runs
        self._segments = shm.segments()
        argv = [*self.launcher, *self._command(), "--announce", "--watch-stdin"]
        self._proc = subprocess.Popen(  # noqa: S603 - our own interpreter and module
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            env={**ros_environment(self.domain_id, localhost=self.localhost), **self.environment},
            start_new_session=True,
            pass_fds=_held_fds(self.domain_id),  # the lease lives as long as the child does
        )
        try:
            self._await_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def _await_ready(self) -> None:
        proc = self._proc
        if proc is None or proc.stdout is None:  # pragma: no cover - start() made both
            raise RuntimeError("the child has no stdout pipe")
        deadline = Clock.now() + self.ready_timeout
        line = b""
        while not line.endswith(b"\n"):
            left = deadline - Clock.now()
            if left <= 0:
                raise SimStartError(
                    f"{self._what} (pid {proc.pid}) did not report ready within "
                    f"{self.ready_timeout:g} s{self._tail_note()}"
                )
            if readable([proc.stdout.fileno()], min(left, 0.2)):
                chunk = os.read(proc.stdout.fileno(), 4096)
                if not chunk:
                    proc.wait(timeout=5)
                    raise SimStartError(
                        f"{self._what} exited ({proc.returncode}) before it was ready"
                        f"{self._tail_note()}"
                    )
                line += chunk
        if not line.startswith(self._ready_line):
            raise SimStartError(f"unexpected first line from {self._what}: {line!r}")

    def poll(self) -> int | None:
        """The exit status, or ``None`` while it runs."""
        return None if self._proc is None else self._proc.poll()

    def tail(self, limit: int = 2000) -> str:
        """The last line the child wrote to stderr (for error messages)."""
        text = self._stderr_text(limit)
        lines = [line for line in (text or "").splitlines() if line.strip()]
        return lines[-1].strip() if lines else ""

    def _stderr_text(self, limit: int | None = None) -> str | None:
        """The last ``limit`` bytes (``None``: all) the child wrote to stderr, decoded; ``None``
        when there is no output to read."""
        if self._stderr is None:
            return None
        try:  # pread: the child writes through the same file offset, which must not move
            fd = self._stderr.fileno()
            size = os.fstat(fd).st_size
            start = 0 if limit is None else max(0, size - limit)
            return os.pread(fd, size - start, start).decode("utf-8", "replace")
        except (OSError, ValueError):
            return None

    def _tail_note(self) -> str:
        tail = self.tail()
        return f"; its last output: {tail}" if tail else ""

    def _signal(self, signum: int) -> None:
        """Signal the child's group while the child is not reaped (its id cannot be reused)."""
        if self._proc is None or self._proc.returncode is not None:
            return
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self._proc.pid, signum)

    def suspend(self, timeout: float = 5.0) -> None:
        """Freeze the sim (SIGSTOP to its group): a stalled simulator, for tests.

        Returns once every thread of the group is stopped: the kernel stops a process's threads
        one by one as each next runs, so on a busy machine a DDS thread could still take an
        action and publish its commit just after the signal was sent.

        Raises:
            TimeoutError: when some thread is still running after ``timeout`` seconds.
        """
        self._signal(signal.SIGSTOP)
        if self._proc is None or self._proc.returncode is not None:
            return
        deadline = Clock.now() + timeout
        while not _group_stopped(self._proc.pid):
            if Clock.now() >= deadline:
                raise TimeoutError(f"the sim's group {self._proc.pid} did not stop in {timeout} s")
            time.sleep(0.005)

    def resume(self) -> None:
        """Undo :meth:`suspend`."""
        self._signal(signal.SIGCONT)

    def stop(self, timeout: float = 3.0) -> int | None:
        """Stop the child and its group: stdin closed, SIGTERM, then SIGKILL (idempotent).

        Returns:
            Its exit status (``None`` if it was never started).
        """
        proc = self._proc
        if proc is None:
            return None
        if proc.returncode is None:
            if proc.stdin is not None:
                with contextlib.suppress(OSError):
                    proc.stdin.close()
            self._signal(signal.SIGTERM)
            self._signal(signal.SIGCONT)  # a suspended child handles SIGTERM only when resumed
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                proc.wait(timeout=timeout)
        if proc.returncode is not None:  # a killed participant leaves its shared memory behind
            shm.remove_dead_since(self._segments)
        for stream in (proc.stdin, proc.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        return proc.returncode

    def close(self) -> None:
        """Stop the child and drop its captured output (idempotent)."""
        self.stop()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None

    def __enter__(self) -> Self:
        return self.start() if self._proc is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class SimProcess(ChildProcess):
    """The built-in sim running as a child process.

    Args:
        config: what to run.
        domain_id: its ROS domain.
        ready_timeout: bound of the wait for the ready line, s.
        localhost: keep discovery on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
        launcher: what the command line is handed to (see :class:`ChildProcess`).
        environment: extra variables of the child (see :class:`ChildProcess`).
    """

    def __init__(
        self,
        config: SimConfig,
        *,
        domain_id: int,
        ready_timeout: float = 30.0,
        localhost: bool = True,
        launcher: Sequence[str] = (),
        environment: Mapping[str, str] | None = None,
    ) -> None:
        super().__init__(
            domain_id=domain_id,
            ready_timeout=ready_timeout,
            localhost=localhost,
            launcher=launcher,
            environment=environment,
        )
        self.config = config

    def _command(self) -> list[str]:
        return [sys.executable, "-m", "marlspec.ros.sim", *self.config.argv()]


def _group_stopped(pgid: int) -> bool:
    """Whether every thread of every process in group ``pgid`` is stopped (or has ended)."""
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat", encoding="ascii") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
            if int(fields[2]) != pgid:
                continue
            for task in os.scandir(f"/proc/{entry.name}/task"):
                with open(f"{task.path}/stat", encoding="ascii") as handle:
                    state = handle.read().rsplit(")", 1)[1].split()[0]
                if state not in "TtZX":
                    return False
        except (OSError, ValueError, IndexError):
            continue  # the process ended while it was read
    return True
