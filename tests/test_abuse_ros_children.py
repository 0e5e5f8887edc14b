"""Child processes (the sim, the fault relay) end with their own exit status and message, never
with SIGABRT: their stdin watcher reads the descriptor, so an interpreter that exits while the
parent's pipe is still open does not abort in its finalization ("Fatal Python error:
_enter_buffered_busy ... <stdin>", exit -6, seen as the relay's start-up abort in CI)."""

from __future__ import annotations

import os
import signal

import pytest

from marlspec.ros import FaultRelay, RelayConfig, SimConfig, SimProcess, SimStartError

pytestmark = pytest.mark.timeout(60)


def test_a_relay_that_finds_no_peer_exits_2_and_says_so_instead_of_aborting(domain):
    relay = FaultRelay(RelayConfig(forward=("/nowhere/odom",), ready_timeout=0.5), domain_id=domain)
    with pytest.raises(SimStartError) as caught:
        relay.start()
    relay.close()
    assert relay.poll() == 2
    assert "exited (2)" in str(caught.value)
    assert "found no peer for /nowhere/odom within 0.5 s" in str(caught.value)


def test_a_sim_stopped_by_sigterm_with_its_stdin_open_exits_0(domain):
    sim = SimProcess(SimConfig(robots=1, rate=0), domain_id=domain).start()
    try:
        os.killpg(sim.pid, signal.SIGTERM)  # the parent's pipe stays open: the watcher waits
        status = sim._proc.wait(timeout=20)  # type: ignore[union-attr]
    finally:
        sim.close()
    assert status == 0
