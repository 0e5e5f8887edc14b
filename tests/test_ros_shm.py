"""Fast DDS shared memory left by killed participants is removed when marlspec reaps the process.

The unit tests make segment and lock files of the shape Fast DDS makes (``fastrtps_`` and 16 hex
digits, the lock file with ``_el``) in a directory of their own, with the lock held by another
process or by nobody. The ROS tests kill real participants (the built-in sim over Fast DDS, and
a node inside the supervised child of ``marlspec check``) with SIGKILL, show that their
segments outlive them with a free lock, and that reaping the process removes them.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from marlspec.ros import SimConfig, SimProcess, shm
from marlspec.ros.testing import wait_until

pytestmark = pytest.mark.timeout(60)

DEAD, LIVE, FRESH, UNLOCKED = (f"fastrtps_{n:016x}" for n in (0xDEAD, 0x11FE, 0xF2E5, 0x0))
DEAD3 = "fastdds_0123456789abcdef"  # Fast DDS 3 names its segments so
HOLD = """
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDONLY)
fcntl.flock(fd, fcntl.LOCK_EX)
print("held", flush=True)
sys.stdin.read()
"""


def _segment(directory: Path, name: str, *, lock: bool = True, age: float = 60.0) -> None:
    (directory / name).write_bytes(b"\0" * 64)
    if lock:
        path = directory / f"{name}_el"
        path.touch()
        then = time.time() - age
        os.utime(path, (then, then))


def _holder(path: Path) -> subprocess.Popen[str]:
    """Another process holding the exclusive flock on ``path``, as a live participant does."""
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    assert proc.stdout.readline() == "held\n"
    return proc


def test_only_segments_with_a_free_old_lock_are_removed(tmp_path):
    _segment(tmp_path, DEAD)
    _segment(tmp_path, DEAD3)
    _segment(tmp_path, LIVE)
    _segment(tmp_path, FRESH, age=0.0)
    _segment(tmp_path, UNLOCKED, lock=False)  # no lock file: nothing proves its owner dead
    (tmp_path / "fastrtps_port7411").write_bytes(b"\0")  # a port: reused by name, never ours
    (tmp_path / "fastrtps_port7411_el").touch()
    (tmp_path / "notes.txt").write_text("not Fast DDS's")
    holder = _holder(tmp_path / f"{LIVE}_el")
    try:
        assert shm.segments(tmp_path) == {DEAD, DEAD3, LIVE, FRESH, UNLOCKED}
        names = [*shm.segments(tmp_path), "fastrtps_port7411", "notes.txt"]
        assert shm.remove_dead(names, tmp_path) == sorted([DEAD, DEAD3])
        left = {p.name for p in tmp_path.iterdir()}
        assert DEAD3 not in left
        assert f"{DEAD3}_el" not in left
        assert DEAD not in left
        assert f"{DEAD}_el" not in left
        assert {LIVE, f"{LIVE}_el", FRESH, f"{FRESH}_el", UNLOCKED, "notes.txt"} <= left
        assert {"fastrtps_port7411", "fastrtps_port7411_el"} <= left
    finally:
        holder.communicate("")  # the participant's process ends: its lock goes with it
    assert shm.remove_dead(shm.segments(tmp_path), tmp_path) == [LIVE]  # FRESH: still young
    assert shm.remove_dead([FRESH], tmp_path, min_age=0.0) == [FRESH]
    assert shm.segments(tmp_path) == {UNLOCKED}


def test_a_lock_file_that_is_no_regular_file_is_left_without_blocking(tmp_path):
    _segment(tmp_path, DEAD, lock=False)
    os.mkfifo(tmp_path / f"{DEAD}_el")  # opened plainly, a FIFO blocks until a writer comes
    (tmp_path / DEAD3).write_bytes(b"\0")
    (tmp_path / f"{DEAD3}_el").mkdir()
    assert shm.remove_dead(shm.segments(tmp_path), tmp_path, min_age=0.0) == []
    assert shm.segments(tmp_path) == {DEAD, DEAD3}


def test_an_unreadable_directory_holds_no_segments(tmp_path):
    assert shm.segments(tmp_path / "absent") == frozenset()
    assert shm.remove_dead([DEAD], tmp_path / "absent") == []


def _segments_of(pid: int) -> frozenset[str]:
    """The segments whose lock ``pid`` holds (``/proc/locks`` names the holder of each flock:
    other processes, another test worker's among them, make segments at the same time)."""
    inodes = set()
    for line in Path("/proc/locks").read_text().splitlines():
        fields = line.split()
        if len(fields) >= 6 and fields[1] == "FLOCK" and fields[4] == str(pid):
            inodes.add(int(fields[5].rsplit(":", 1)[1]))
    held = set()
    for name in shm.segments():
        with contextlib.suppress(OSError):
            if (shm.SHM_DIR / f"{name}_el").stat().st_ino in inodes:
                held.add(name)
    return frozenset(held)


def _own_segments(pid: int, timeout: float = 10.0) -> frozenset[str]:
    made: frozenset[str] = frozenset()

    def appeared() -> bool:
        nonlocal made
        made = _segments_of(pid)
        return bool(made)

    if not wait_until(appeared, timeout):
        pytest.skip("Fast DDS made no shared-memory segment here (its SHM transport is off)")
    return made


def test_a_killed_sim_leaves_no_segment_once_stopped(domain):
    sim = SimProcess(SimConfig(robots=1, rate=0), domain_id=domain).start()
    try:
        made = _own_segments(sim.pid)
        assert wait_until(lambda: _older_than(made, shm.MIN_AGE), 5.0)
        os.killpg(sim.pid, signal.SIGKILL)  # a crash: Fast DDS cannot clean up
        with _held(made):  # its locks, free now, held so that no other clean-up takes them first
            assert made <= shm.segments(), "the killed sim's segment went by itself"
    finally:
        sim.stop()
    assert not made & shm.segments(), "stop() left the killed sim's shared memory"


@contextlib.contextmanager
def _held(names: frozenset[str]) -> Iterator[None]:
    """Hold the locks of ``names`` once their owner is dead (any other clean-up leaves them)."""
    import fcntl

    fds = []
    try:
        for name in names:
            try:
                fd = os.open(shm.SHM_DIR / f"{name}_el", os.O_RDONLY)
            except FileNotFoundError:  # in the moment since the kill
                pytest.skip("another process's clean-up removed the killed sim's segment first")
            fds.append(fd)
            assert wait_until(lambda fd=fd: _locked(fcntl, fd), 10.0)
        yield
    finally:
        for fd in fds:
            os.close(fd)  # closing the descriptor drops its flock


def _locked(fcntl: Any, fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    return True


def _older_than(names: frozenset[str], age: float) -> bool:
    now = time.time()
    for name in names:
        try:
            if now - (shm.SHM_DIR / f"{name}_el").stat().st_mtime < age:
                return False
        except OSError:
            continue
    return True


PARTICIPANT = """
import sys
from marlspec.conformance.child import attach

conn, rest = attach(sys.argv[1:])
from marlspec.ros._deps import rclpy_module
from rclpy.signals import SignalHandlerOptions

rclpy = rclpy_module()
context = rclpy.Context()
rclpy.init(context=context, domain_id=int(rest[0]), signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("marlspec_shm_probe", context=context)
conn.send(("ready",))  # every message of a child is a (kind, ...) tuple
conn.recv()  # never sent: the test kills this process
"""


def test_the_supervised_child_removes_a_killed_participants_segment(domain, tmp_path):
    from marlspec.conformance.child import Child

    (tmp_path / "shm_participant.py").write_text(textwrap.dedent(PARTICIPANT))
    child = Child(
        "shm_participant",
        [str(domain)],
        env={"PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])},
    )
    child.start()
    try:
        assert child.receive(timeout=30.0) == ("ready",)
        assert child.pid is not None
        made = _own_segments(child.pid)
        assert wait_until(lambda: _older_than(made, shm.MIN_AGE), 5.0)
        assert not made & set(shm.remove_dead(made)), "a live participant's segment was removed"
        assert made <= shm.segments()
    finally:
        child.kill()  # SIGKILL to the tree, then the dead segments that came since start
    assert not made & shm.segments(), "kill() left the participant's shared memory"
