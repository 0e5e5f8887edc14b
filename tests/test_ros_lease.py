"""ROS domain leases (``ros/process.py``): an id is never handed to a second holder while
anything of the first may still speak on it. No ROS import: the children here are plain
interpreters that speak the child protocol (a ready line, then wait for stdin to close)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from marlspec.ros import ChildProcess, SimStartError, lease_domain

_WAIT_FOR_STDIN = (
    "import os, sys\n"
    "print('marlspec-sim ready', flush=True)\n"
    "while os.read(sys.stdin.fileno(), 4096):\n"
    "    pass\n"
)


class Waiting(ChildProcess):
    """A child that is ready at once and runs until its stdin closes (as a sim does)."""

    def _command(self) -> list[str]:
        return [sys.executable, "-c", _WAIT_FOR_STDIN]


def test_a_domain_stays_held_while_a_child_started_on_it_runs(tmp_path):
    lease = lease_domain(tmp_path)
    child = Waiting(domain_id=lease.domain_id, ready_timeout=30.0).start()
    others = []
    try:
        lease.release()  # the parent gives the id back; its child still runs on that domain
        others = [lease_domain(tmp_path) for _ in range(100)]
        assert lease.domain_id not in {other.domain_id for other in others}
        with pytest.raises(SimStartError, match="every ROS domain id"):
            lease_domain(tmp_path)  # the child's id is the only one left, and it is held
        child.stop()
        assert child.poll() is not None
        again = lease_domain(tmp_path)
        assert again.domain_id == lease.domain_id
        again.release()
    finally:
        child.stop()
        for other in others:
            other.release()


def test_an_id_given_back_is_handed_out_again_only_when_no_other_is_free(tmp_path):
    first = lease_domain(tmp_path)
    first.release()
    second = lease_domain(tmp_path)  # the same process starts at the same id: the next one
    assert second.domain_id != first.domain_id
    rest = [lease_domain(tmp_path) for _ in range(99)]
    try:
        assert first.domain_id not in {lease.domain_id for lease in rest}
        last = lease_domain(tmp_path)  # none other free: the cooling one after all
        assert last.domain_id == first.domain_id
        last.release()
    finally:
        second.release()
        for lease in rest:
            lease.release()


def test_a_lease_never_given_back_is_taken_at_once_and_held_across_processes(tmp_path):
    lease = lease_domain(tmp_path)
    try:
        # a fresh lock file (never released) has no cooldown; a second process cannot take it
        # (and the child starts its search where this process does: at the held id)
        code = (
            f"import os; os.getpid = lambda: {os.getpid()}; "
            "from marlspec.ros import lease_domain; "
            f"print(lease_domain({str(tmp_path)!r}).domain_id)"
        )

        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
        )
        assert int(out.stdout) != lease.domain_id
    finally:
        lease.release()
