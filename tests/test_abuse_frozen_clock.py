"""A check run by a test that stops time still ends: a hang is TO-1 or TO-2 within its bound.

The pytest plugin and the API run the check in the user's own test process, and a test may
freeze time: freezegun replaces ``time.monotonic``, ``time.perf_counter`` and ``time.time`` and
rebinds every module attribute that is one of the real functions (``subprocess``'s and
``threading``'s ``_time`` among them), or a test patches ``time.monotonic`` itself. The checking
process computed its deadlines from ``time.monotonic`` looked up at each call, and waited in
``multiprocessing.connection.wait``, which does too: with time stopped the deadline never came,
and an env that hung in ``step`` hung the gate for good. Now every bound of the checking process
is on :class:`marlspec._clock.Clock` or on none (``poll`` with a timeout).

freezegun is not installed here: :data:`FREEZE` does what it does to the clocks (and more: it
spares no module, where freezegun leaves ``threading`` and ``multiprocessing`` alone, and its
clocks read one instant). Each check runs in a child interpreter bounded by :data:`BOUND_S`, so
that a regression fails the test instead of hanging the suite.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(240)

ROOT = Path(__file__).resolve().parent.parent
HANGS_IN_STEP = f"{ROOT}/conformance/envs/mutants.py:HangsForeverInStep"
HANGS_IN_GET_ACTION = f"{ROOT}/conformance/agents/mutants.py:HangsInGetAction"
GRID = "marlspec.envs.references:MaskedGrid"
BOUND_S = 45.0
"""How long a check with a 1 s timeout may take on a loaded machine (it takes about 2 s)."""

FREEZE = """
import sys
import time


def frozen(*args):
    return 1_000_000_000.0


def frozen_ns(*args):
    return 1_000_000_000 * 10**9


def freeze():
    # as freezegun's start(): every module attribute that is a real clock, then the time module
    for name in ("monotonic", "perf_counter", "time", "monotonic_ns", "perf_counter_ns", "time_ns"):
        real = getattr(time, name)
        fake = frozen_ns if name.endswith("_ns") else frozen
        for module in list(sys.modules.values()):
            try:
                attributes = list(vars(module).items())
            except TypeError:
                continue
            for attribute, value in attributes:
                if value is real:
                    setattr(module, attribute, fake)
        setattr(time, name, fake)
"""

CHECKS = {
    "env": f"marlspec.conformance.check_env({HANGS_IN_STEP!r}, timeout=1)",
    "agent": (
        f"marlspec.conformance.check_agent({HANGS_IN_GET_ACTION!r}, env={GRID!r}, episodes=2, "
        "timeout=1)"
    ),
}


def _run_frozen(script: str) -> subprocess.CompletedProcess[str]:
    """``script`` (with :data:`FREEZE` in it) in a child interpreter, bounded by
    :data:`BOUND_S` (``subprocess.TimeoutExpired`` past it)."""
    return subprocess.run(
        [sys.executable, "-c", "import json\n" + script],
        capture_output=True,
        text=True,
        timeout=BOUND_S,
        check=False,
    )


def check_with_time_frozen(check: str, *, import_first: bool) -> set[str]:
    """The clauses of the check's violations, run with time frozen; ``import_first``: marlspec
    is imported before time stops (a test module's import), else after (the pytest plugin
    imports the check inside the test)."""
    script = FREEZE + textwrap.dedent(
        f"""
        if {import_first!r}:
            import marlspec.conformance.agent_check
            import marlspec.conformance.check
        freeze()
        import marlspec.conformance

        report = {CHECKS[check]}
        print(json.dumps(sorted({{f.clause for f in report.violations}})))
        """
    )
    try:
        out = _run_frozen(script)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the {check} check did not end within {BOUND_S:g} s with time frozen")
    assert out.returncode == 0, out.stderr
    return set(json.loads(out.stdout.splitlines()[-1]))


@pytest.mark.parametrize("import_first", [True, False], ids=["imported-before", "imported-after"])
def test_an_env_that_hangs_in_step_is_to1_while_time_stands_still(import_first: bool) -> None:
    assert check_with_time_frozen("env", import_first=import_first) == {"TO-1"}


def test_an_agent_that_hangs_in_get_action_is_to2_while_time_stands_still() -> None:
    assert check_with_time_frozen("agent", import_first=False) == {"TO-2"}


def test_the_fault_checks_step_watch_times_a_slow_step_while_time_stands_still() -> None:
    """``check --faults`` times each step of the connector in the checking process (TO-1 past
    its step_timeout + slack, a step that returned late but returned); it read
    ``time.perf_counter``, which read 0 s for a 0.3 s step with time frozen: no finding."""
    script = FREEZE + textwrap.dedent(
        """
        from types import SimpleNamespace

        from marlspec.checks import FindingLog, Mode
        from marlspec.conformance.faults import _Watch

        freeze()
        log = FindingLog(Mode.COLLECT)
        watch = _Watch(log, 0.05)
        watch.on_episode_start(SimpleNamespace(episode=0))
        watch.before_step(SimpleNamespace(episode=0, step=0))
        time.sleep(0.3)  # a step that returned, late
        watch.after_step(SimpleNamespace(episode=0, step=0))
        watch.on_episode_end(SimpleNamespace(episode=0))
        print(json.dumps([[f.clause for f in log.findings], watch.episodes[0].seconds]))
        """
    )
    out = _run_frozen(script)
    assert out.returncode == 0, out.stderr
    clauses, seconds = json.loads(out.stdout.splitlines()[-1])
    assert clauses == ["TO-1"]
    assert seconds >= 0.3


def test_the_ros_connector_keeps_its_bounds_while_time_stands_still() -> None:
    """A user's own test may drive the ROS connector env with time frozen: its commit and
    connect deadlines read ``time.monotonic`` at each look, so a robot that never published
    kept the build waiting for good (ROS-4 never came). They are on ``Clock`` now."""
    pytest.importorskip("rclpy")
    script = FREEZE + textwrap.dedent(
        """
        from marlspec.ros import RosGraphError, Ros2ParallelEnv, SimConfig, SimFaults
        from marlspec.ros.testing import isolated_domain, running_sim

        sim = SimConfig(robots=2, rate=0, faults=SimFaults(silent=("robot_1",)))
        with isolated_domain() as domain, running_sim(sim, domain):
            freeze()
            try:
                Ros2ParallelEnv(sim.connector(domain_id=domain, connect_timeout=1.0))
            except RosGraphError as err:
                print(json.dumps([f.clause for f in err.findings]))
        """
    )
    try:
        out = _run_frozen(script)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the connector's build did not end within {BOUND_S:g} s with time frozen")
    assert out.returncode == 0, out.stderr[-3000:]
    assert json.loads(out.stdout.splitlines()[-1]) == ["ROS-4"]
