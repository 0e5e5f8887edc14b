"""Reading one message from a child's socket: bounded in time and size, and from the child alone.

The child writes ``multiprocessing.connection`` frames (a 4-byte big-endian length, or ``-1``
and an 8-byte one, then the bytes). ``Connection.recv_bytes`` blocks until a whole frame is in:
a child that writes a length and part of a frame and stops hung the checker for good. And any
process the child forks inherits its socket: a fork of the agent's process that ran on into
marlspec's code sent its own "result" and "finished", and the parent took them for the child's
(a broken agent passed). Here every read waits with a deadline, and on Linux the socket carries
the sender's process id with each piece (``SO_PASSCRED``): a piece from any other process than
the child is an intruder, never read as the child's.
"""

from __future__ import annotations

import socket
import struct

from marlspec._clock import Clock, readable

__all__ = ["Intruder", "PartialMessage", "TooLong", "pass_credentials", "read_message"]

_CREDENTIALS = getattr(socket, "SCM_CREDENTIALS", None)
_PASSCRED = getattr(socket, "SO_PASSCRED", None)
_UCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid
_ANCILLARY = socket.CMSG_SPACE(_UCRED.size) if _CREDENTIALS is not None else 0
_PIECE = 1 << 20
_GRACE_S = 2.0
"""How long a frame may take to arrive once it has begun, s (plus 1 s per 100 MB it claims)."""


class PartialMessage(Exception):
    """The child wrote part of a message and stopped."""


class TooLong(Exception):
    """The child claimed a message longer than the parent reads."""


class Intruder(Exception):
    """A process other than the child wrote on its socket (``pid``: that process)."""

    def __init__(self, pid: int) -> None:
        super().__init__(pid)
        self.pid = pid


def pass_credentials(sock: socket.socket) -> None:
    """Have ``sock`` (the parent's end) carry each sender's process id (Linux; elsewhere
    nothing: the sender is not checked)."""
    if _PASSCRED is not None:
        sock.setsockopt(socket.SOL_SOCKET, _PASSCRED, 1)


def read_message(sock: socket.socket, pid: int, limit: int) -> bytes:
    """One whole frame from ``sock``, which is readable now, written by process ``pid``.

    Raises:
        EOFError: the socket is closed.
        PartialMessage: the frame did not come whole within its grace.
        TooLong: the frame claims more than ``limit`` bytes.
        Intruder: another process wrote (part of) it.
        OSError: the socket failed.
    """
    deadline = Clock.now() + _GRACE_S  # not time.monotonic: the checker's may be stopped
    (size,) = struct.unpack("!i", _read(sock, 4, pid, deadline))
    if size == -1:
        (size,) = struct.unpack("!Q", _read(sock, 8, pid, deadline))
    if size < 0 or size > limit:
        raise TooLong(f"a message of {size} bytes (at most {limit} are read)")
    return _read(sock, size, pid, deadline + size / 1e8)


def _read(sock: socket.socket, size: int, pid: int, deadline: float) -> bytes:
    data = bytearray()
    while len(data) < size:
        try:  # what is there already, without waiting (the fd's own flags stay blocking)
            piece, ancillary, _flags, _address = sock.recvmsg(
                min(size - len(data), _PIECE), _ANCILLARY, socket.MSG_DONTWAIT
            )
        except BlockingIOError:
            left = deadline - Clock.now()
            if left <= 0 or not readable([sock.fileno()], left):
                raise PartialMessage(
                    f"{len(data)} of {size} bytes of a message, then nothing"
                ) from None
            continue
        if not piece:
            raise EOFError
        for level, kind, payload in ancillary:
            if level == socket.SOL_SOCKET and kind == _CREDENTIALS and len(payload) >= 4:
                sender = _UCRED.unpack_from(payload)[0] if len(payload) >= _UCRED.size else -1
                if sender != pid:
                    raise Intruder(sender)
        data += piece
    return bytes(data)
