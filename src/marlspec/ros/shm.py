"""Fast DDS shared-memory segments whose process died without removing them (no ROS imports).

Fast DDS (the middleware marlspec's ROS 2 nodes run on) gives each participant a segment in
``/dev/shm``, ``fastrtps_`` (Fast DDS 2; ``fastdds_`` in 3) and sixteen characters, and holds
an exclusive ``flock`` on its lock file (the segment's name and ``_el``) for as long as the
participant lives. A participant destroyed in order removes both; one whose process is killed
leaves them for good (about half a megabyte each, in memory: ``/dev/shm`` is a tmpfs). Fast
DDS's own ``fastdds shm clean`` removes them by the test this module makes: a lock file that
nobody holds has no live owner.

The processes marlspec starts and may have to kill (:class:`~marlspec.ros.process.ChildProcess`,
the supervised child of ``marlspec check``) note the segments there are when they start and,
once reaped, remove the dead ones that appeared since (:func:`remove_dead_since`). A segment
whose lock file is held, is younger than :data:`MIN_AGE` (between its creation and its lock),
is not a regular file or cannot be read is left alone; so is every file that is not a segment
(Fast DDS's ports are reused by name).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import stat
import time
from collections.abc import Iterable
from pathlib import Path

__all__ = ["MIN_AGE", "SHM_DIR", "remove_dead", "remove_dead_since", "segments"]

SHM_DIR = Path("/dev/shm")  # noqa: S108 - where Fast DDS puts its segments on Linux
"""Where Fast DDS keeps its segments on Linux."""

MIN_AGE = 0.5
"""Seconds a lock file must have existed before its free lock counts as a dead owner: Fast DDS
creates the file and then locks it, microseconds apart."""

_SEGMENT = re.compile(r"(?:fastrtps|fastdds)_[0-9a-z]{16}")


def segments(directory: Path = SHM_DIR) -> frozenset[str]:
    """The names of the Fast DDS segments in ``directory`` (none when it cannot be listed)."""
    try:
        names = os.listdir(directory)
    except OSError:
        return frozenset()
    return frozenset(name for name in names if _SEGMENT.fullmatch(name))


def remove_dead_since(before: frozenset[str]) -> list[str]:
    """:func:`remove_dead` of the segments in :data:`SHM_DIR` that are not in ``before`` (what
    :func:`segments` listed when a process that may be killed was started)."""
    return remove_dead(segments() - before)


def remove_dead(
    names: Iterable[str], directory: Path = SHM_DIR, min_age: float = MIN_AGE
) -> list[str]:
    """Remove the segments among ``names`` whose owner is gone, with their lock files.

    Returns:
        The names removed, sorted.
    """
    removed: list[str] = []
    for name in sorted(names):
        if _SEGMENT.fullmatch(name) and _remove_if_dead(directory, name, min_age):
            removed.append(name)
    return removed


def _remove_if_dead(directory: Path, name: str, min_age: float) -> bool:
    lock = directory / f"{name}_el"
    try:  # never blocks: a FIFO put there (by code in a child, say) would hang a plain open
        fd = os.open(lock, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:  # no lock file (or not ours to read): nothing proves its owner dead
        return False
    try:
        status = os.fstat(fd)
        if not stat.S_ISREG(status.st_mode) or time.time() - status.st_mtime < min_age:
            return False  # not a lock file Fast DDS made, or one it may be about to lock
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held: its participant lives
            return False
        try:  # the segment first: while the lock file is there and held, no one reuses the name
            os.unlink(directory / name)
        except FileNotFoundError:
            pass
        except OSError:  # another user's file in the sticky directory: leave both
            return False
        with contextlib.suppress(OSError):
            os.unlink(lock)
        return True
    finally:
        os.close(fd)
