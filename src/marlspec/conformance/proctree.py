"""A supervised child's process tree, found and killed through Linux ``/proc``.

A supervised child makes itself a *child subreaper* (:func:`become_subreaper`) before it imports
user code, so every process that code starts stays below it, even one that leaves its process
group and session and whose parent exits (a daemon's double fork): orphans go to the nearest
subreaper above them, the child, instead of init. :func:`kill_tree` stops the child, kills
every process below it (as long as new ones keep appearing, a few rounds), then its process group
and every process of its session. Elsewhere than Linux, or once the child itself has exited (its
orphans have gone to init), what left the child's session is beyond reach.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
from collections.abc import Collection

__all__ = [
    "become_subreaper",
    "children",
    "kill_adopted",
    "kill_below",
    "kill_tree",
    "live_children",
]

_PR_SET_CHILD_SUBREAPER = 36
_ROUNDS = 100
"""How often :func:`kill_tree` looks again for processes that appeared below the child."""


def become_subreaper() -> bool:
    """Make this process the reaper of every orphan below it (Linux ``prctl``); whether it is."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def kill_tree(leader: int) -> None:
    """SIGKILL everything below ``leader``, its process group and its session; waits for nothing.

    ``leader`` is stopped first (SIGSTOP), so it starts nothing more while its descendants are
    killed, and stays alive to adopt (and keep within reach) the children of each one killed.
    """
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(leader, signal.SIGSTOP)
    kill_below(leader)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(leader, signal.SIGKILL)
    for pid in _session_members(leader):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.kill(leader, signal.SIGKILL)  # a leader that left its own group


def kill_below(root: int) -> None:
    """SIGKILL every process below ``root`` (``root`` itself lives on), in rounds until two in a
    row find none it has not signalled yet (at most :data:`_ROUNDS`).

    Each round stops each process it has not met before, then kills it: a stopped process forks
    nothing more, and a child it forked before is adopted by ``root`` (the subreaper) once it is
    killed, so a later round finds that child. Processes met before (killed: dead or zombies,
    which nobody reaps while ``root`` lives) are neither signalled nor walked again, so a round
    stays short however many ended before: a process that keeps replacing itself (fork, the
    parent exits, over and over) outran rounds that read every zombie's state.
    """
    met: set[int] = set()
    empty = 0
    for _ in range(_ROUNDS):
        below = _unmet_below(root, met) if _CHILDREN_FILES else _descendants(root)
        if not below:
            empty += 1  # one may fall between a parent's exit and its child's adoption
            if empty == 2:
                return
            continue
        empty = 0
        for stop in (signal.SIGSTOP, signal.SIGKILL):
            for pid in below:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, stop)
        met.update(below)


def _unmet_below(root: int, met: set[int]) -> list[int]:
    """Every process below ``root`` not in ``met``, zombies included (signalling one does
    nothing), without walking below those in ``met``."""
    found: list[int] = []
    todo = [pid for pid in _children(root) if pid not in met]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo += [c for c in _children(pid) if c not in met]
    return found


def kill_adopted(keep: Collection[int]) -> None:
    """SIGKILL and reap every child of this process, and what is below it, but those in
    ``keep`` (this process's own children).

    For a process that made itself a subreaper (:func:`become_subreaper`) and starts children
    only through ``keep``: any other child is an orphan it adopted, left behind by a child that
    exited (a daemon, say).
    """
    me = os.getpid()
    for pid, _, rest in _stat_fields():
        if int(rest[0]) != me or pid in keep:
            continue
        kill_below(pid)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError, OSError):
            os.waitpid(pid, 0)  # ours now: reap it, or it stays a zombie until we exit


def _stat_fields() -> list[tuple[int, bytes, list[bytes]]]:
    """``(pid, state, [ppid, pgrp, session, ...])`` of every process (``/proc/PID/stat``)."""
    out = []
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for entry in entries:
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as file:
                stat = file.read()
        except OSError:
            continue
        fields = stat[stat.rfind(b")") + 2 :].split()  # after "pid (comm) "
        if len(fields) > 4:
            out.append((int(entry), fields[0], fields[1:]))
    return out


def children(pid: int) -> tuple[set[int], set[int]]:
    """The children of ``pid``: those alive, and the zombies (ended, not reaped)."""
    if _CHILDREN_FILES:
        states = [(c, _state(c)) for c in _children(pid)]
    else:
        states = [(c, state) for c, state, rest in _stat_fields() if int(rest[0]) == pid]
    live = {c for c, state in states if state not in (None, b"Z")}
    return live, {c for c, state in states if state == b"Z"}


def live_children(pid: int) -> set[int]:
    """The live (not zombie) children of ``pid``."""
    return children(pid)[0]


def _children(pid: int) -> list[int]:
    """``pid``'s children as the kernel lists them per thread (``/proc/PID/task/TID/children``,
    zombies included): each list is read in one go, where a scan of every ``/proc/PID/stat``
    reads them one by one while they come and go (a process that keeps forking and exiting is
    missed by it)."""
    found: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return found
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children", "rb") as file:
                found += [int(c) for c in file.read().split()]
        except (OSError, ValueError):
            continue
    return found


def _state(pid: int) -> bytes | None:
    """The state letter of ``pid`` (``b"Z"``: a zombie), ``None`` once it is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as file:
            stat = file.read()
    except OSError:
        return None
    return stat[stat.rfind(b")") + 2 :][:1]


_CHILDREN_FILES = os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children")
"""Whether this kernel lists children per thread (``CONFIG_PROC_CHILDREN``, on by default);
else the whole ``/proc`` is scanned."""


def _descendants(root: int) -> list[int]:
    """Every live process below ``root`` (zombies left out: they are dead, and have no
    children)."""
    if _CHILDREN_FILES:
        found, todo = [], _children(root)
        while todo:
            pid = todo.pop()
            if _state(pid) in (None, b"Z"):
                continue
            found.append(pid)
            todo += _children(pid)
        return found
    children: dict[int, list[int]] = {}
    for pid, state, rest in _stat_fields():
        if state != b"Z":
            children.setdefault(int(rest[0]), []).append(pid)
    found, todo = [], list(children.get(root, ()))
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, ()))
    return found


def _session_members(sid: int) -> list[int]:
    """Every process whose session id is ``sid``."""
    return [pid for pid, _, rest in _stat_fields() if rest[2] == str(sid).encode()]
