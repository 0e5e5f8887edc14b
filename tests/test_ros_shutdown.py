"""Clean shutdown: no thread, child process or ROS node is left behind, whatever happened, and
the ``marlspec sim`` command starts and stops on request."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from marlspec.ros import SimConfig, SimExited, SimFaults, SimProcess, embedded_env
from marlspec.ros._deps import events_executor, rclpy_module
from marlspec.ros.testing import isolated_domain, leaked_threads, pid_alive, wait_until

pytestmark = pytest.mark.timeout(60)

MARLSPEC = Path(sys.executable).with_name("marlspec")


class GraphObserver:
    """A node of its own that lists the node names of its domain."""

    def __init__(self, domain: int) -> None:
        rclpy = rclpy_module()
        from rclpy.signals import SignalHandlerOptions

        self.context = rclpy.Context()
        rclpy.init(
            context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO
        )
        self.node = rclpy.create_node("marlspec_observer", context=self.context)
        self.executor = events_executor(self.context)
        self.executor.add_node(self.node)

    def names(self) -> set[str]:
        self.executor.spin_once(timeout_sec=0.01)
        return set(self.node.get_node_names())

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def test_close_leaves_no_thread_process_or_node():
    before = threading.enumerate()  # what other tests in this process left is not ours
    env = embedded_env(SimConfig(robots=3, rate=50), max_steps=20)
    child = env.sim.pid
    domain = env.config.domain_id
    watcher = GraphObserver(domain)
    try:
        env.reset(seed=0)
        env.step(dict.fromkeys(env.agents, 1))

        def connectors() -> set[str]:
            return {n for n in watcher.names() if n.startswith("marlspec_connector_")}

        # discovery is per node and asynchronous: wait for both, not for the sim alone
        assert wait_until(lambda: "marlspec_sim" in watcher.names(), 10.0)
        assert wait_until(lambda: bool(connectors()), 10.0)
        ours = connectors()
        assert len(ours) == 1
        assert leaked_threads("marlspec-ros-spin")
        env.close()
        env.close()  # idempotent
        assert leaked_threads(besides=before) == []
        assert not pid_alive(child)
        # a node that said goodbye goes at once; one whose process was killed after its
        # grace (a loaded host) goes when its DDS lease (20 s) ends: a leak never does
        assert wait_until(lambda: not (watcher.names() & (ours | {"marlspec_sim"})), 25.0)
    finally:
        env.close()
        watcher.close()


def test_close_after_a_dead_sim_leaves_nothing_behind():
    before = threading.enumerate()
    env = embedded_env(SimConfig(robots=2, rate=0, faults=SimFaults(die_at=2)), step_timeout=5.0)
    child = env.sim.pid
    env.reset(seed=0)
    with pytest.raises(SimExited):
        env.step(dict.fromkeys(env.agents, 1))
    env.close()
    assert leaked_threads(besides=before) == []
    assert not pid_alive(child)


def test_a_step_waiting_when_the_env_is_closed_elsewhere_returns_at_once():
    env = embedded_env(SimConfig(robots=2, rate=0), step_timeout=30.0)
    env.reset(seed=0)
    env.sim.suspend()
    errors: list[BaseException] = []

    def step() -> None:
        try:
            env.step(dict.fromkeys(env.agents, 1))
        except BaseException as err:
            errors.append(err)

    stepper = threading.Thread(target=step, name="stepper")
    stepper.start()
    assert wait_until(lambda: env.stats.resends > 0 or not stepper.is_alive(), 5.0)
    start = time.monotonic()
    env.close()  # what the trainer does to an env it abandons after a timeout
    stepper.join(5.0)
    assert not stepper.is_alive()
    assert time.monotonic() - start < 5.0
    assert errors
    assert "closed" in str(errors[0])
    assert leaked_threads("marlspec-ros") == []


def test_the_sim_exits_when_its_parent_is_killed(tmp_path):
    with isolated_domain() as domain:
        code = textwrap.dedent(
            f"""
            import sys, threading
            from marlspec.ros import SimConfig, SimProcess
            sim = SimProcess(SimConfig(robots=1, rate=10), domain_id={domain}).start()
            print(sim.pid, flush=True)
            threading.Event().wait()
            """
        )
        parent = subprocess.Popen(
            [sys.executable, "-c", code], stdout=subprocess.PIPE, start_new_session=True
        )
        try:
            ready, _, _ = select.select([parent.stdout], [], [], 30.0)
            assert ready, "the parent did not start its sim"
            child = int(parent.stdout.readline())
            assert pid_alive(child)
            os.killpg(parent.pid, signal.SIGKILL)  # no cleanup code runs in the parent
            parent.wait(5.0)
            assert wait_until(lambda: not pid_alive(child), 10.0)
        finally:
            if parent.poll() is None:
                os.killpg(parent.pid, signal.SIGKILL)
                parent.wait(5.0)


def test_a_sim_process_that_cannot_start_says_why():
    from marlspec.ros import SimStartError

    class Refused(SimConfig):  # SimConfig refuses bad values itself: the sim must too
        def argv(self):
            return [*SimConfig.argv(self), "--node-name=bad name"]

    process = SimProcess(Refused(robots=2), domain_id=1, ready_timeout=20.0)
    with pytest.raises(SimStartError, match="exited"):
        process.start()
    process.close()
    assert process.poll() is not None


def test_marlspec_sim_runs_until_interrupted():
    with isolated_domain():
        proc = subprocess.Popen(
            [str(MARLSPEC), "sim", "--robots", "2", "--rate", "50"],
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        try:
            ready, _, _ = select.select([proc.stderr], [], [], 30.0)
            assert ready
            banner = proc.stderr.readline().decode()
            assert "marlspec sim: 2 robots, 50 Hz" in banner
            proc.send_signal(signal.SIGINT)
            assert proc.wait(10.0) == 0
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5.0)


def test_marlspec_sim_rejects_bad_options_in_one_line():
    out = subprocess.run(
        [str(MARLSPEC), "sim", "--robots", "0"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == "marlspec sim: robots must be >= 1, got 0"


def test_a_script_that_never_closes_its_env_still_exits_cleanly():
    """A Trainer used without ``with`` never closes the env its factory built; the connector
    closes it at interpreter exit (a spinning executor there used to abort: exit code 134)."""
    with isolated_domain():
        code = textwrap.dedent(
            """
            from marlspec import RandomAgent, Trainer
            from marlspec.ros import SimConfig, embedded_env
            trainer = Trainer(
                lambda: embedded_env(SimConfig(robots=2, rate=0), max_steps=3), RandomAgent(0)
            )
            print(trainer.run(1, seed=0).ok, flush=True)
            """
        )
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=50, check=False
        )
    assert done.stdout.strip() == "True", done.stderr[-2000:]
    assert done.returncode == 0, done.stderr[-2000:]
    assert "terminate called" not in done.stderr
