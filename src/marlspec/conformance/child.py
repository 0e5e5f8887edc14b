"""A supervised child interpreter: a socket to talk over, bounded waits, kill the whole tree.

The child runs ``python -m MODULE FD - ARGS...`` in its own session, with stdout and stderr sent
to a pipe the parent drains into a bounded buffer (:class:`OutputTail`: the last 64 KiB, so
nothing it prints reaches the checker's stdout, fills a disk or is read whole), and a connected
socket at file descriptor ``FD``. :func:`attach` is the child's side; it also puts the parent's
``sys.path`` in front of the child's, so a target or factory the parent could import (a test
module, a directory added at run time) imports there too.

The parent watches the child process itself as well as the socket (a process the env forked
may hold the socket open after the child died), and killing a child kills everything below it
(:mod:`.proctree`: the child is a subreaper, so a daemon that left its session is still below
it), its process group and any process of its session.
:func:`stop_all` does that for every live child at once and refuses new ones; the CLI calls it
on SIGINT and SIGTERM.

Every bound here is kept on :class:`~.clock.Clock` or on none (``poll`` with a timeout), never on
``time.monotonic`` looked up at the call: the checking process may be the user's own test, and a
test that freezes time (freezegun, a patched ``time.monotonic``) made a hung env hang the gate for
good. For the same reason the waits are not ``multiprocessing.connection.wait`` nor
``Popen.wait(timeout=...)``, whose deadlines read the clock that test stopped.
"""

from __future__ import annotations

import atexit
import contextlib
import faulthandler
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

from marlspec._clock import Clock, readable
from marlspec.errors import LoadError, frame_site
from marlspec.ros import shm

from . import proctree, transfer, wire

__all__ = [
    "Child",
    "ChildDied",
    "ChildRefused",
    "ChildTimeout",
    "OutputTail",
    "adopt_orphans",
    "attach",
    "hang_site",
    "stop_all",
]

_SYS_PATH_VAR = "MARLSPEC_PARENT_SYS_PATH"
"""Carries the parent's ``sys.path`` to the child (as ``multiprocessing``'s spawn does)."""

TAIL_BYTES = 64 * 1024
"""How much of a child's output the parent keeps (the last bytes)."""

STACKS_SIGNAL = signal.SIGUSR1
"""Asks a child for its threads' stacks (``faulthandler``, registered by :func:`attach`
before any user code, which may take the signal over)."""
STACKS_WAIT_S = 1.0
"""How long the parent waits for a hung child's stacks before it kills it, s."""
_FRAME = re.compile(r'^\s+File "(?P<file>.+)", line (?P<line>\d+) in (?P<func>\S+)', re.M)

_LIVE: set[Child] = set()
"""Every child started and not yet killed (for :func:`stop_all`)."""
_STOPPING = threading.Event()
_ADOPTING = threading.Event()
"""Set by :func:`adopt_orphans`: this process is a subreaper whose only children are ours."""


def adopt_orphans() -> None:
    """Make this process (the CLI's) the reaper of what its children leave behind when they
    exit, so that :meth:`Child.kill_tree` can kill it; only for a process that starts children
    through :class:`Child` alone."""
    if proctree.become_subreaper():
        _ADOPTING.set()


class ChildTimeout(Exception):
    """The child sent nothing within the bound (it has been killed).

    Attributes:
        stacks: what the child printed when asked for its stacks before it was killed
            (``faulthandler``'s dump; empty when it printed nothing in time).
    """

    def __init__(self, message: str, stacks: str = "") -> None:
        super().__init__(message)
        self.stacks = stacks

    @property
    def where(self) -> str:
        """Where the child's main thread was: :func:`hang_site` of :attr:`stacks`."""
        return hang_site(self.stacks)


def hang_site(dump: str, frames: int = 3) -> str:
    """The innermost ``frames`` frames of the main thread in a ``faulthandler`` dump
    (``"step (envs/slow.py:12) <- run (envs/slow.py:30)"``; empty when there are none).

    The main thread is the dump's last thread: ``faulthandler`` lists the newest thread first.
    """
    blocks = re.split(r"^(?=(?:Current thread|Thread) 0x)", dump, flags=re.M)
    threads = [b for b in blocks if b.startswith(("Thread 0x", "Current thread 0x"))]
    if not threads:
        return ""
    found = list(_FRAME.finditer(threads[-1]))[:frames]
    return " <- ".join(frame_site(m["file"], m["line"], m["func"]) for m in found)


HASH_SEED_VAR = "PYTHONHASHSEED"
MAX_MESSAGE_BYTES = 1 << 30
"""The longest message the parent reads from a child (a longer one: the child is lost)."""


def hash_seeds(environ: Mapping[str, str] = os.environ) -> tuple[str, str]:
    """The hash seeds of a check's child and of the child that runs it again to compare: the
    one this process was given (``1`` when none or ``random``), and the next one (they always
    differ). ``hash()`` of a str, and so the order of a set of strings, is the same within one
    process and differs between processes with different seeds."""
    given = environ.get(HASH_SEED_VAR, "")
    first = int(given) if given.isdigit() and int(given) <= 4294967295 else 1
    return str(first), str((first + 1) % 4294967296)


class ChildDied(Exception):
    """The child's end closed: it exited or was killed.

    Attributes:
        exitcode: its exit code (negative: the signal that killed it), if known.
        reason: why the parent killed it, when it did so for what it sent (``None`` otherwise).
    """

    def __init__(self, exitcode: int | None, reason: str | None = None) -> None:
        self.exitcode = exitcode
        self.reason = reason
        super().__init__(f"the child process died ({self.how})")

    @property
    def how(self) -> str:
        """``exit code 3``, ``signal 9 (SIGKILL)``, or the reason the parent killed it."""
        if self.reason is not None:
            return f"killed by marlspec: {self.reason}"
        return describe_exit(self.exitcode)


class ChildRefused(ChildDied):
    """The parent refused a value the child sent (one :func:`.transfer.loads` does not load)
    and killed the child: the value is not transferable, the child did not die by itself."""


def _malformed(message: Any, shape: Callable[[Any], str | None] | None) -> str | None:
    """What is wrong with ``message`` (``None``: nothing)."""
    if type(message) is not tuple or not message or type(message[0]) is not str:
        return f"a message that is not a (kind, ...) tuple: a {type(message).__name__}"
    if shape is None:
        return None
    try:
        return shape(message)
    except Exception as err:  # the check itself tripped on it: malformed too
        return f"a malformed {message[0]!r} message ({type(err).__name__})"


def describe_exit(code: int | None) -> str:
    """``signal 11 (SIGSEGV)``, ``exit code 3`` or ``unknown``."""
    if code is None:
        return "unknown"
    if code < 0:
        try:
            return f"signal {-code} ({signal.Signals(-code).name})"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"


def stop_all() -> None:
    """Kill every live child and whatever it started, and refuse to start new ones.

    Safe to call from a signal handler: it only sends signals (it waits for nothing); the
    children are reaped when their owners close them. Later calls of :meth:`Child.start`,
    :meth:`Child.send` and :meth:`Child.receive` raise ``KeyboardInterrupt``.
    """
    _STOPPING.set()
    for child in list(_LIVE):
        child.kill_tree()


def _refuse_when_stopping() -> None:
    if _STOPPING.is_set():
        raise KeyboardInterrupt("marlspec is stopping")


class OutputTail:
    """Drains a pipe in a thread, keeping only its last ``limit`` bytes."""

    def __init__(self, fd: int, limit: int = TAIL_BYTES) -> None:
        self._fd = fd
        self._limit = limit
        self._buffer = bytearray()
        self._lock = threading.Lock()
        self._done = threading.Event()
        self.grew = threading.Event()
        """Set whenever output arrives (the reader clears it)."""
        self.total = 0
        """Bytes read so far."""
        self._thread = threading.Thread(
            target=self._pump, name="marlspec-child-output", daemon=True
        )
        self._thread.start()

    def _pump(self) -> None:
        try:
            while not self._done.is_set():
                if not readable([self._fd], 0.2):
                    continue
                chunk = os.read(self._fd, 1 << 16)
                if not chunk:
                    return
                with self._lock:
                    self.total += len(chunk)
                    self._buffer += chunk
                    if len(self._buffer) > self._limit:
                        del self._buffer[: len(self._buffer) - self._limit]
                self.grew.set()
        except (OSError, ValueError):
            return
        finally:
            os.close(self._fd)

    def finish(self, timeout: float = 1.0) -> None:
        """Read until every writer has closed the pipe (at most ``timeout`` s), then stop."""
        self._thread.join(timeout)
        self._done.set()

    def since(self, offset: int) -> str:
        """What was read after the first ``offset`` bytes (as much of it as is kept)."""
        with self._lock:
            kept = len(self._buffer)
            start = max(0, kept - (self.total - offset))
            data = bytes(self._buffer[start:])
        return data.decode("utf-8", "replace")

    def text(self, chars: int = 2000) -> str:
        """The last ``chars`` characters read."""
        with self._lock:
            data = bytes(self._buffer[-4 * chars :])
        return data.decode("utf-8", "replace")[-chars:]


class Child:
    """One child interpreter running ``module`` (started by :meth:`start`)."""

    def __init__(
        self,
        module: str,
        args: Sequence[str] = (),
        *,
        prefix: str = "marlspec-",
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.module = module
        self.args = list(args)
        self.prefix = prefix
        self.env = dict(env or {})
        """Variables set in the child's environment on top of this process's."""
        self._process: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None
        self._sock: socket.socket | None = None  # the same socket, read by wire
        self._pidfd: int | None = None
        self._tail: OutputTail | None = None
        self._segments: frozenset[str] | None = None  # Fast DDS's, before the child started

    @property
    def pid(self) -> int | None:
        """The child's process id while it is not reaped."""
        process = self._process
        return None if process is None or process.returncode is not None else process.pid

    @property
    def alive(self) -> bool:
        """Whether the child runs."""
        return self._process is not None and self._peek() is None

    @property
    def output_tail(self) -> str:
        """The last lines the child (and whatever it started) wrote."""
        tail = self._tail
        return "" if tail is None else tail.text()

    def _peek(self) -> int | None:
        """The exit code once the child has ended, without reaping it (so its process group
        id cannot be reused while its group is killed); ``None`` while it runs."""
        process = self._process
        if process is None or process.returncode is not None:
            return None if process is None else process.returncode
        try:
            info = os.waitid(os.P_PID, process.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:  # reaped by someone else
            return process.poll()
        if info is None or info.si_pid == 0:
            return None
        return info.si_status if info.si_code == os.CLD_EXITED else -info.si_status

    def _await_exit(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` s for the child to end by itself (not reaping it)."""
        deadline = Clock.now() + timeout
        while (code := self._peek()) is None:
            left = deadline - Clock.now()
            if left <= 0:
                return None
            if self._pidfd is not None:
                readable([self._pidfd], left)
            else:
                Clock.sleep(min(left, 0.02))
        return code

    def start(self) -> None:
        """Start the child (killing a previous one).

        Raises:
            KeyboardInterrupt: :func:`stop_all` was called.
            LoadError: the interpreter cannot be started (one line; it was exit 3, "a bug in
                marlspec", for a Python this user may not run).
        """
        self.kill()
        _refuse_when_stopping()
        ours, theirs = socket.socketpair()
        wire.pass_credentials(ours)  # each piece read says which process wrote it
        out_read, out_write = os.pipe()
        command = [sys.executable, "-m", self.module, str(theirs.fileno()), "-", *self.args]
        self._segments = shm.segments()
        try:
            self._process = subprocess.Popen(  # noqa: S603 - our own interpreter and module
                command,
                pass_fds=(theirs.fileno(),),
                env={
                    **os.environ,
                    **self.env,
                    _SYS_PATH_VAR: json.dumps([str(p) for p in sys.path]),
                },
                stdin=subprocess.DEVNULL,
                stdout=out_write,
                stderr=out_write,
                start_new_session=True,
            )
        except BaseException as err:
            ours.close()
            os.close(out_read)
            if isinstance(err, OSError):  # this machine's, not marlspec's nor the target's
                raise LoadError(
                    f"cannot start the checking child ({command[0]} -m {self.module}): "
                    f"{err.strerror or err}"
                ) from None
            raise
        finally:
            theirs.close()
            os.close(out_write)
        _LIVE.add(self)
        self._tail = OutputTail(out_read)
        self._conn, self._sock = Connection(os.dup(ours.fileno())), ours
        with contextlib.suppress(AttributeError, OSError):  # Linux >= 5.3; else poll
            self._pidfd = os.pidfd_open(self._process.pid)
        if _STOPPING.is_set():  # stop_all() ran while it started
            self.kill()
            _refuse_when_stopping()

    def send(self, message: Any) -> None:
        """Send one picklable message.

        Raises:
            ChildDied: the child is gone.
            KeyboardInterrupt: :func:`stop_all` was called.
        """
        _refuse_when_stopping()
        if self._conn is None:
            raise ChildDied(self.exitcode())
        try:
            self._conn.send(message)
        except (BrokenPipeError, OSError):
            _refuse_when_stopping()
            raise ChildDied(self.kill(wait=2.0)) from None

    def receive(self, timeout: float, shape: Callable[[Any], str | None] | None = None) -> Any:
        """The next message, waiting at most ``timeout`` seconds.

        Every message is a tuple whose first item is a str (its kind); ``shape``, when given,
        says what else is wrong with one (``None``: nothing). A message that is not such a
        tuple, or that ``shape`` refuses, kills the child (:class:`ChildDied` with the reason):
        what the child sends is the user's code's to make, and the parent never indexes a
        malformed one.

        The wait ends as soon as a message comes or the child process ends, even when a process
        it started still holds the socket open.

        Raises:
            ChildTimeout: nothing came (the child is killed).
            ChildDied: the child exited (whatever it started is killed).
            KeyboardInterrupt: :func:`stop_all` was called.
        """
        _refuse_when_stopping()
        conn, process, sock = self._conn, self._process, self._sock
        if conn is None or process is None or sock is None:
            raise ChildDied(self.exitcode())
        deadline = Clock.now() + timeout
        while True:
            ready = self._wait(conn, deadline - Clock.now())
            _refuse_when_stopping()
            if ready == "message":
                try:  # bounded in length and time, and written by the child alone
                    data = wire.read_message(sock, process.pid, MAX_MESSAGE_BYTES)
                except wire.PartialMessage as err:
                    stacks = self._stacks()
                    self.kill()
                    raise ChildTimeout(f"it sent {err} (waited {timeout:g} s)", stacks) from None
                except wire.TooLong as err:  # the child lives on, waiting: no wait
                    raise ChildDied(self.kill(), f"it claimed {err}") from None
                except wire.Intruder as err:
                    reason = (
                        f"process {err.pid}, not the checked process {process.pid}, wrote on its "
                        "channel (a fork of the checked process ran on into marlspec's code)"
                    )
                    raise ChildDied(self.kill(), reason) from None
                except (EOFError, OSError):
                    raise ChildDied(self.kill(wait=5.0)) from None
                try:  # never pickle.loads: what the child sends must not run code here
                    message = transfer.loads(data)
                except transfer.ForeignObject as err:  # the child lives on, waiting: no wait
                    raise ChildRefused(self.kill(), str(err)) from None
                except (SystemExit, KeyboardInterrupt):  # the caller's signal handler, which
                    self.kill()  # ran while loads did: no allowed object raises one
                    raise
                except (Exception, GeneratorExit) as err:  # not one of our pickles
                    reason = f"it sent bytes that are not a message ({type(err).__name__})"
                    raise ChildDied(self.kill(), reason) from None
                why = _malformed(message, shape)
                if why is not None:  # user code wrote on the channel: the child lives on
                    raise ChildDied(self.kill(), f"it sent {why}")
                return message
            if ready == "exited":
                raise ChildDied(self.kill(wait=5.0))
            if deadline - Clock.now() <= 0:
                stacks = self._stacks()
                self.kill()
                raise ChildTimeout(f"no answer within {timeout:g} s", stacks)

    def _stacks(self) -> str:
        """Ask the running child for its stacks; what it printed (bounded by
        :data:`STACKS_WAIT_S`; empty when nothing came)."""
        process, tail = self._process, self._tail
        if process is None or tail is None or self._peek() is not None:
            return ""
        before = tail.total
        try:
            os.kill(process.pid, STACKS_SIGNAL)
        except OSError:
            return ""
        deadline = Clock.now() + STACKS_WAIT_S
        seen, quiet_since = before, Clock.now()
        while Clock.now() < deadline:  # until the dump stops growing for 0.1 s
            tail.grew.wait(0.02)
            tail.grew.clear()
            now = Clock.now()
            if tail.total != seen:
                seen, quiet_since = tail.total, now
            elif seen > before and now - quiet_since >= 0.1:
                break
        return tail.since(before)

    def _wait(self, conn: Connection, left: float) -> str:
        """``"message"`` (or the socket closed), ``"exited"``, or ``""`` (time is up)."""
        fds = [conn.fileno()]
        if self._pidfd is not None:
            fds.append(self._pidfd)
        slice_s = max(0.0, left) if self._pidfd is not None else min(max(0.0, left), 0.1)
        try:
            ready = readable(fds, slice_s)
        except OSError:
            return "message"
        if fds[0] in ready:
            return "message"
        if ready or self._peek() is not None:
            try:
                last = conn.poll(0)  # a message sent just before it exited
            except (EOFError, OSError):
                last = False
            return "message" if last else "exited"
        return ""

    def exitcode(self, wait: float = 0.0) -> int | None:
        """The exit code, waiting up to ``wait`` seconds for the child to end."""
        return self._await_exit(wait) if wait else self._peek()

    def kill_tree(self) -> None:
        """Send SIGKILL to the child's process group and to every process of its session
        (waits for nothing)."""
        process = self._process
        if process is None or process.returncode is not None:
            return  # reaped: its ids may belong to someone else now
        proctree.kill_tree(process.pid)
        if _ADOPTING.is_set():  # what a child that exited left behind came to us
            proctree.kill_adopted({c.pid for c in list(_LIVE) if c.pid is not None})

    def kill(self, wait: float = 0.0) -> int | None:
        """Kill the child and everything it started (idempotent); return its exit code.

        Args:
            wait: how long an ending child may take to exit by itself first (so that its own
                exit code is the one returned, not SIGKILL's).
        """
        process, conn = self._process, self._conn
        code: int | None = None
        if process is not None:
            if wait:
                code = self._await_exit(wait)
            self.kill_tree()  # also when the child has exited: what it started may live on
            if self._await_exit(5.0) is not None:  # not Popen.wait(timeout=): see the docstring
                reaped = process.wait()
                code = reaped if code is None else code
            if self._segments is not None:  # a killed ROS participant leaves its shared memory
                shm.remove_dead_since(self._segments)
                self._segments = None
        if conn is not None:
            conn.close()
        if self._sock is not None:
            self._sock.close()
        if self._pidfd is not None:
            with contextlib.suppress(OSError):
                os.close(self._pidfd)
        if self._tail is not None:
            self._tail.finish()
        self._process = self._conn = self._sock = self._pidfd = None
        _LIVE.discard(self)
        return code

    def close(self, quit_message: Any = None) -> None:
        """Ask the child to quit (if ``quit_message``), then make sure it and all it started
        are gone."""
        conn, process = self._conn, self._process
        if process is not None and process.returncode is None:
            proctree.kill_below(process.pid)  # before it exits, or its orphans escape to init
        if quit_message is not None and conn is not None and not _STOPPING.is_set():
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(quit_message)
                self._await_exit(2.0)
        self.kill()


PARENT_POLL_S = 0.5
"""How often a child looks whether its parent is gone, where it cannot wait on a pidfd."""


def _watch_parent() -> None:
    """Kill this child and everything below it once its parent is gone (a daemon thread).

    The child runs in a session of its own, so nothing else ends it when the process that
    checks dies without cleaning up (SIGKILL, or a caller of the Python API killed by a signal
    it has no handler for); it would run the user's code on with nobody to report to. The
    thread waits on a pidfd of the parent (Linux), else looks at ``os.getppid()`` every
    :data:`PARENT_POLL_S`.
    """
    parent = os.getppid()
    if parent <= 1:  # already orphaned: nobody to watch
        return

    def watch() -> None:
        handle = -1
        with contextlib.suppress(OSError, AttributeError):
            handle = os.pidfd_open(parent)
        try:
            while os.getppid() == parent:
                if handle >= 0:
                    readable([handle], None)  # readable once the parent has exited
                else:
                    Clock.sleep(PARENT_POLL_S)
        finally:
            if handle >= 0:
                os.close(handle)
        proctree.kill_below(os.getpid())
        os._exit(128 + signal.SIGHUP)

    threading.Thread(target=watch, name="marlspec-parent-watch", daemon=True).start()


def _kill_below_at_exit(pid: int) -> None:
    """At this child's own exit, what it started dies first: once it has exited, its orphans
    go to init, beyond the parent's reach (a process that kept replacing itself outlived a check
    whose child exited right after its "finished", before the parent's kill). Not in a fork of
    it that exits: that one's ``pid`` is another."""
    if os.getpid() == pid:
        proctree.kill_below(pid)


def attach(argv: Sequence[str]) -> tuple[Connection, list[str]]:
    """The child's side: stdout and stderr to the log (``-``: they already are, a pipe the
    parent drains), the parent's ``sys.path`` first; return the connection and the remaining
    arguments."""
    proctree.become_subreaper()  # before user code: all it starts stays below this process
    atexit.register(_kill_below_at_exit, os.getpid())
    _watch_parent()
    fd, log_path, rest = int(argv[0]), argv[1], list(argv[2:])
    parent_path = json.loads(os.environ.pop(_SYS_PATH_VAR, "[]"))
    sys.path[:0] = [p for p in parent_path if p not in sys.path]
    if log_path != "-":
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        os.dup2(log, 1)
        os.dup2(log, 2)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    faulthandler.register(STACKS_SIGNAL, file=sys.stderr, all_threads=True)
    return Connection(fd), rest
