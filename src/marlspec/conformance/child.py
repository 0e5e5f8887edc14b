"""A supervised child interpreter: a socket to talk over, bounded waits, kill the whole group.

The child runs ``python -m MODULE FD LOG ARGS...`` in its own session, with stdout and stderr
sent to a log file (so nothing it prints reaches the checker's stdout) and a connected socket at
file descriptor ``FD``. :func:`attach` is the child's side; it also puts the parent's
``sys.path`` in front of the child's, so a target or factory the parent could import (a test
module, a directory added at run time) imports there too.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

__all__ = ["Child", "ChildDied", "ChildTimeout", "attach"]

_SYS_PATH_VAR = "MARLSPEC_PARENT_SYS_PATH"
"""Carries the parent's ``sys.path`` to the child (as ``multiprocessing``'s spawn does)."""


class ChildTimeout(Exception):
    """The child sent nothing within the bound (it has been killed)."""


class ChildDied(Exception):
    """The child's end closed: it exited or was killed.

    Attributes:
        exitcode: its exit code (negative: the signal that killed it), if known.
    """

    def __init__(self, exitcode: int | None) -> None:
        self.exitcode = exitcode
        super().__init__(f"the child process died ({describe_exit(exitcode)})")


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


class Child:
    """One child interpreter running ``module`` (started by :meth:`start`)."""

    def __init__(self, module: str, args: Sequence[str] = (), *, prefix: str = "marlspec-") -> None:
        self.module = module
        self.args = list(args)
        self.log_file = Path(tempfile.mkstemp(prefix=prefix, suffix=".log")[1])
        self._process: subprocess.Popen[bytes] | None = None
        self._conn: Connection | None = None

    @property
    def alive(self) -> bool:
        """Whether the child runs."""
        return self._process is not None and self._process.poll() is None

    @property
    def output_tail(self) -> str:
        """The last lines the child wrote."""
        try:
            return self.log_file.read_text(errors="replace")[-2000:]
        except OSError:
            return ""

    def start(self) -> None:
        """Start the child (killing a previous one)."""
        self.kill()
        ours, theirs = socket.socketpair()
        command = [
            sys.executable,
            "-m",
            self.module,
            str(theirs.fileno()),
            str(self.log_file),
            *self.args,
        ]
        try:
            self._process = subprocess.Popen(  # noqa: S603 - our own interpreter and module
                command,
                pass_fds=(theirs.fileno(),),
                env={**os.environ, _SYS_PATH_VAR: json.dumps([str(p) for p in sys.path])},
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())

    def send(self, message: Any) -> None:
        """Send one picklable message.

        Raises:
            ChildDied: the child is gone.
        """
        if self._conn is None:
            raise ChildDied(self.exitcode())
        try:
            self._conn.send(message)
        except (BrokenPipeError, OSError):
            code = self.exitcode()
            self.kill()
            raise ChildDied(code) from None

    def receive(self, timeout: float) -> Any:
        """The next message, waiting at most ``timeout`` seconds.

        Raises:
            ChildTimeout: nothing came (the child is killed).
            ChildDied: the child exited.
        """
        conn = self._conn
        if conn is None:
            raise ChildDied(self.exitcode())
        try:
            ready = conn.poll(timeout)
        except (EOFError, OSError):
            ready = True
        if not ready:
            self.kill()
            raise ChildTimeout(f"no answer within {timeout:g} s")
        try:
            return conn.recv()
        except (EOFError, OSError):
            code = self.exitcode(wait=5.0)
            self.kill()
            raise ChildDied(code) from None

    def exitcode(self, wait: float = 0.0) -> int | None:
        """The exit code, waiting up to ``wait`` seconds for the child to end."""
        process = self._process
        if process is None:
            return None
        with contextlib.suppress(subprocess.TimeoutExpired):
            return process.wait(timeout=wait) if wait else process.poll()
        return None

    def kill(self) -> None:
        """Kill the child and everything it started (idempotent)."""
        process, conn = self._process, self._conn
        self._process = self._conn = None
        if conn is not None:
            conn.close()
        if process is not None:
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(process.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=5)

    def close(self, quit_message: Any = None) -> None:
        """Ask the child to quit (if ``quit_message``), make sure it is gone, drop the log."""
        if quit_message is not None and self._conn is not None and self._process is not None:
            with contextlib.suppress(BrokenPipeError, OSError, subprocess.TimeoutExpired):
                self._conn.send(quit_message)
                self._process.wait(timeout=2)
        self.kill()
        self.log_file.unlink(missing_ok=True)


def attach(argv: Sequence[str]) -> tuple[Connection, list[str]]:
    """The child's side: redirect stdout and stderr to the log, put the parent's ``sys.path``
    first, return the connection and the remaining arguments."""
    fd, log_path, rest = int(argv[0]), argv[1], list(argv[2:])
    parent_path = json.loads(os.environ.pop(_SYS_PATH_VAR, "[]"))
    sys.path[:0] = [p for p in parent_path if p not in sys.path]
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
    os.dup2(log, 1)
    os.dup2(log, 2)
    sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
    sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
    return Connection(fd), rest
