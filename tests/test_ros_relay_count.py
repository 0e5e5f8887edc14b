"""What the fault relay says it did, read by its parent on real ROS 2: it says its first fault at
once, its final count when it stops (marked final, before its node is closed), and a count that
is not final never reads as "no fault fired"."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from marlspec.ros import (
    FaultRelay,
    FaultRule,
    FaultSchedule,
    RelayConfig,
    Ros2ParallelEnv,
    SimConfig,
    start_relay,
)
from marlspec.ros.injection import FaultPlan, Injection
from marlspec.ros.testing import running_sim, wait_until

pytestmark = pytest.mark.timeout(60)

LOCKSTEP = SimConfig(robots=2, rate=0, seed=3)
# messages 0 (the start-up commit) and 1 (the reset's) pass; every later odometry is duplicated
FROM_THE_FIRST_STEP = FaultSchedule(
    rule=(FaultRule(topic="/robot_*/odom", start=2, duplicate=1.0),)
)


def test_the_relay_says_its_first_fault_at_once_and_its_final_count_when_it_stops(domain):
    # the count was said every 0.2 s and at a clean stop only: a short run's last line was one
    # from its start (a fresh-clone CI run read 8 of at least 60), and a step met a fault the
    # relay had not said yet, the count check --faults reads after every step call
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain)
        relay, relayed = start_relay(connector, FROM_THE_FIRST_STEP, domain_id=domain)
        try:
            assert relay.said() == 0  # said as it became ready
            with Ros2ParallelEnv(relayed) as env:
                env.reset(seed=1)
                assert relay.said() == 0
                env.step(dict.fromkeys(env.agents, 0))
                assert relay.said() is not None
                assert relay.said() >= 1  # no wait: said before the copies left the relay
                for _ in range(3):
                    env.step(dict.fromkeys(env.agents, 0))
                received = env.stats.received
                said = relay.said()
        finally:
            relay.close()
    assert relay.applied_final
    # two robots' odometry, duplicated at each of 4 steps (and at the commit of the stop the
    # env's close sends, when it came before the relay stopped); the final count is never
    # below what the relay had said before it (an early line taken for the last word was)
    assert said is not None
    assert said >= 1  # said at once at the first fault, then every 0.2 s: a lower bound
    assert relay.applied >= max(said, 2 * 4)
    # every duplicated one came twice; the messages before the rule's start (the reset's) came
    # once, and how many of those the connector counted is timing (19 of 8 pairs, once)
    assert received >= 2 * 2 * 4


def test_a_sigterm_alone_stops_the_relay_at_once_with_its_final_count(domain):
    # the SIGTERM handler set the Event the main thread waits on; run while the main thread
    # held that Event's lock, it waited on itself and only the SIGKILL 3 s later ended it
    with running_sim(LOCKSTEP, domain):
        connector = LOCKSTEP.connector(domain_id=domain)
        relay, relayed = start_relay(connector, FROM_THE_FIRST_STEP, domain_id=domain)
        try:
            with Ros2ParallelEnv(relayed) as env:
                env.reset(seed=1)
                env.step(dict.fromkeys(env.agents, 0))
            os.kill(relay.pid, signal.SIGTERM)  # stdin stays open: the signal alone stops it
            assert wait_until(lambda: relay.poll() is not None, 10.0)
        finally:
            relay.close()
    assert relay.poll() == 0
    assert relay.applied_final
    assert relay.applied >= 2  # the step's (and the stop's the env's close sent, if it came)


def test_the_relays_signal_handler_takes_no_lock():
    from marlspec.ros.process import StopRequest

    # where the main thread's wait holds its Event's lock (just woken by the stdin watcher)
    stopping = StopRequest()
    handled = threading.Event()

    def signalled_while_the_lock_is_held() -> None:
        with stopping.closed._cond:  # type: ignore[attr-defined]
            stopping.on_signal(signal.SIGTERM, None)
        handled.set()

    threading.Thread(target=signalled_while_the_lock_is_held, daemon=True).start()
    assert handled.wait(5.0)
    assert stopping.is_set()


def test_a_fault_that_met_the_episodes_step_counts_however_recent(domain):
    # Injection.stepped() reads what the relay said after each step call: a fault said only at
    # the next 0.2 s line read as 0 there, the episode's count, "none of its faults fired"
    plan = FaultPlan((FROM_THE_FIRST_STEP,), seed=0)
    with running_sim(LOCKSTEP, domain):
        injection = Injection(LOCKSTEP.connector(domain_id=domain), plan)
        try:
            injection.before_reset(0)  # episode 0 runs under the faults
            relay = injection.relay
            assert relay is not None
            assert wait_until(lambda: relay.said() is not None, 5.0)
            with Ros2ParallelEnv(injection.config) as env:
                env.reset(seed=0)
                injection.stepped()
                env.step(dict.fromkeys(env.agents, 0))
                injection.stepped()
            probe = injection.before_reset(1)  # the episode after: no faults
        finally:
            injection.close()
    assert probe.injected is not None
    assert probe.injected >= 1  # the first of the two robots' at once, the second within 0.2 s


def test_a_count_that_is_not_final_is_no_verdict_that_none_fired():
    from marlspec.ros.injection import _episode_count

    relay = FaultRelay(RelayConfig(forward=("/robot_0/odom",)), domain_id=0)  # never started
    cases = [
        # (said by the last step call, the closed relay's count, final) -> the episode's count
        ((0, 5, True), 0),  # none had fired by the last step: those after it met no step
        ((3, 9, True), 3),
        ((None, 4, True), 4),
        ((None, 0, True), 0),  # it stopped and said 0: none fired
        ((None, 2, False), 2),  # killed, but it had said a fault: they fired
        ((None, 0, False), None),  # killed having said 0: unknown, not "none fired"
        ((None, None, False), None),
    ]
    for (said, applied, final), expected in cases:
        relay.applied, relay.applied_final = applied, final
        assert _episode_count(said, relay) == expected, (said, applied, final)
