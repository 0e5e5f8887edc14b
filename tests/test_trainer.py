"""The trainer's public behaviour: arguments, agents, failures, stopping, determinism."""

from __future__ import annotations

import gc
import queue
import threading
import time

import gymnasium
import numpy as np
import pytest
from corpus import ReferenceEnv, mutants

from marlspec import (
    Callback,
    ContractViolation,
    EndReason,
    EventDigest,
    LoadError,
    RandomAgent,
    RunStatus,
    StepTimeout,
    Trainer,
)
from marlspec.envs.rendezvous import RendezvousEnv


class Spy(Callback):
    def __init__(self):
        self.events = []
        self.steps = []
        self.ends = []
        self.exceptions = []

    def on_train_start(self, data):
        self.events.append(data.event.value)

    def after_step(self, data):
        self.events.append(data.event.value)
        self.steps.append(data)

    def on_episode_end(self, data):
        self.events.append(data.event.value)
        self.ends.append(data)

    def on_exception(self, data):
        self.events.append(data.event.value)
        self.exceptions.append(data)

    def on_train_end(self, data):
        self.events.append(data.event.value)


class Zeros:
    """Duck-typed agent: always action 0, remembers the ids it was asked for."""

    def __init__(self):
        self.asked = []

    def get_action(self, request):
        self.asked.append(request.agents)
        return dict.fromkeys(request.agents, 0)


def test_a_run_returns_a_summary_of_what_happened():
    with Trainer(ReferenceEnv, RandomAgent(seed=0)) as trainer:
        summary = trainer.run(episodes=3, seed=7)
    assert summary.status is RunStatus.COMPLETED
    assert (summary.episodes, summary.steps) == (3, 15)
    assert summary.ok
    assert len(summary.returns) == 3


def test_one_agent_object_controls_several_ids_and_is_asked_once_per_step():
    shared, other = Zeros(), Zeros()
    agents = {"agent_0": shared, "agent_1": other, "agent_2": shared}
    with Trainer(ReferenceEnv, agents) as trainer:
        trainer.run(episodes=1, seed=0)
    assert shared.asked[0] == ("agent_0", "agent_2")
    assert other.asked[0] == ("agent_1",)
    assert len(shared.asked) == ReferenceEnv.max_cycles
    assert shared.asked[-1] == ("agent_0",)  # agent_2 left at step 2


def test_heterogeneous_agents_each_get_their_own_ids():
    agents = {"agent_0": RandomAgent(seed=1), "agent_1": Zeros(), "agent_2": RandomAgent(seed=2)}
    spy = Spy()
    with Trainer(ReferenceEnv, agents, [spy]) as trainer:
        trainer.run(episodes=1, seed=0)
    assert all(step.actions["agent_1"] == 0 for step in spy.steps)


def test_an_agents_mapping_must_cover_every_possible_agent():
    with pytest.raises(ValueError, match="missing \\['agent_2'\\]"):
        Trainer(ReferenceEnv, {"agent_0": Zeros(), "agent_1": Zeros()})


def test_an_object_without_get_action_is_refused_with_a_clear_error():
    with pytest.raises(TypeError, match="has no get_action"):
        Trainer(ReferenceEnv, object())


def test_something_that_is_not_an_env_is_a_load_error():
    with pytest.raises(LoadError, match="not a PettingZoo"):
        Trainer(42, Zeros())


def test_a_raising_env_factory_is_a_load_error():
    def broken():
        raise OSError("simulator not found")

    with pytest.raises(LoadError, match="simulator not found"):
        Trainer(broken, Zeros())


@pytest.mark.parametrize(
    ("kwargs", "error"),
    [({"episodes": -1}, ValueError), ({"episodes": 1.5}, ValueError), ({"seed": "0"}, TypeError)],
)
def test_bad_run_arguments_are_refused(kwargs, error):
    trainer = Trainer(ReferenceEnv, Zeros())
    with pytest.raises(error):
        trainer.run(**kwargs)


def test_an_agent_answering_for_the_wrong_ids_breaks_tc1():
    class Greedy:
        def get_action(self, request):
            return {"agent_0": 0, "agent_1": 0, "agent_2": 0, "stranger": 1}

    with Trainer(ReferenceEnv, Greedy(), validation="collect") as trainer:
        summary = trainer.run(episodes=1, raise_on_failure=False)
    assert [f.clause for f in summary.findings] == ["TC-1"]
    assert summary.exceptions[0].source == "agent"


def test_an_agent_returning_a_non_mapping_breaks_tc1():
    class Listy:
        def get_action(self, request):
            return [0, 0, 0]

    with Trainer(ReferenceEnv, Listy(), validation="collect") as trainer:
        summary = trainer.run(episodes=1, raise_on_failure=False)
    assert [f.clause for f in summary.findings] == ["TC-1"]


def test_an_action_outside_its_space_breaks_sp4():
    class Wild:
        def get_action(self, request):
            return dict.fromkeys(request.agents, 7)

    with Trainer(ReferenceEnv, Wild(), validation="collect") as trainer:
        summary = trainer.run(episodes=1, raise_on_failure=False)
    assert {f.clause for f in summary.findings} == {"SP-4"}


def test_an_agent_that_raises_is_exc2_and_the_error_is_reraised_after_closing():
    class Crashing:
        def get_action(self, request):
            raise ZeroDivisionError("policy blew up")

    spy = Spy()
    trainer = Trainer(ReferenceEnv, Crashing(), [spy])
    with pytest.raises(ZeroDivisionError):
        trainer.run(episodes=2)
    assert spy.events[-3:] == ["on_exception", "on_episode_end", "on_train_end"]
    assert [f.clause for f in trainer.last_summary.findings] == ["EXC-2"]
    assert spy.ends[0].reason is EndReason.FAILED


def test_a_callback_that_raises_is_exc3():
    class Bad(Callback):
        def after_step(self, data):
            raise RuntimeError("logger disk full")

    trainer = Trainer(ReferenceEnv, Zeros(), [Bad()], validation="collect")
    summary = trainer.run(episodes=1, raise_on_failure=False)
    assert [f.clause for f in summary.findings] == ["EXC-3"]
    info = summary.exceptions[0]
    assert (info.scope, info.origin_episode, info.origin_step) == ("run", 0, 0)


def test_a_raise_in_on_exception_is_kept_not_lost():
    class Fragile(Callback):
        def on_exception(self, data):
            raise ValueError("cannot even log it")

    trainer = Trainer(mutants.RaisesInStep, Zeros(), [Fragile()])
    summary = trainer.run(episodes=1, raise_on_failure=False)
    assert summary.status is RunStatus.FAILED
    assert [type(e) for e in summary.unreported] == [ValueError]


def test_keyboard_interrupt_closes_every_scope_then_propagates():
    class Interrupting(Callback):
        def after_step(self, data):
            if data.step == 1:
                raise KeyboardInterrupt

    spy = Spy()
    trainer = Trainer(ReferenceEnv, Zeros(), [Interrupting(), spy])
    with pytest.raises(KeyboardInterrupt):
        trainer.run(episodes=3)
    assert spy.events.count("on_train_end") == 1
    assert spy.events[-1] == "on_train_end"


def test_keyboard_interrupt_propagates_even_without_raise_on_failure():
    class Interrupting(Callback):
        def after_step(self, data):
            raise KeyboardInterrupt

    spy = Spy()
    trainer = Trainer(ReferenceEnv, Zeros(), [Interrupting(), spy], validation="collect")
    with pytest.raises(KeyboardInterrupt):  # a Ctrl-C is the user's stop, never a summary
        trainer.run(episodes=3, raise_on_failure=False)
    assert spy.events[-1] == "on_train_end"


def test_run_called_from_inside_a_run_is_refused_and_the_outer_run_is_intact():
    class Reentrant(Callback):
        def on_train_start(self, data):
            self.trainer = trainer

        def after_step(self, data):
            if data.step == 0:
                try:
                    self.trainer.run(episodes=1)
                except RuntimeError as err:
                    self.refused = err

    reentrant, spy = Reentrant(), Spy()
    trainer = Trainer(ReferenceEnv, Zeros(), [reentrant, spy])
    summary = trainer.run(episodes=2, seed=0)
    assert "already running" in str(reentrant.refused)
    assert summary.status is RunStatus.COMPLETED
    assert summary.findings == ()
    assert spy.events.count("on_train_start") == 1
    assert trainer.run(episodes=1).status is RunStatus.COMPLETED  # free again after it returns


def test_an_uncaught_refused_reentry_is_the_callbacks_failure_not_the_validators():
    class Reentrant(Callback):
        def after_step(self, data):
            trainer.run(episodes=1)

    trainer = Trainer(ReferenceEnv, Zeros(), [Reentrant()], validation="collect")
    summary = trainer.run(episodes=1, raise_on_failure=False)
    assert [f.clause for f in summary.findings] == ["EXC-3"]
    assert isinstance(summary.exceptions[0].error, RuntimeError)


def test_request_stop_ends_the_run_after_the_current_step():
    class Stopper(Callback):
        def on_train_start(self, data):
            self.control = data.control

        def after_step(self, data):
            if data.step == 1:
                self.control.request_stop("enough")

    spy = Spy()
    with Trainer(ReferenceEnv, Zeros(), [Stopper(), spy]) as trainer:
        summary = trainer.run(episodes=5)
    assert summary.status is RunStatus.STOPPED
    assert (summary.episodes, summary.steps, summary.stop_reason) == (1, 2, "enough")
    assert spy.ends[0].reason is EndReason.STOPPED


def test_max_steps_ends_an_episode_with_reason_step_limit():
    spy = Spy()
    with Trainer(ReferenceEnv, Zeros(), [spy], max_steps=3) as trainer:
        summary = trainer.run(episodes=2)
    assert summary.steps == 6
    assert [e.reason for e in spy.ends] == [EndReason.STEP_LIMIT] * 2


def test_a_timeout_without_a_factory_ends_the_run_cleanly():
    env = mutants.HangsInStep()
    release = threading.Event()
    env.release = release
    try:
        trainer = Trainer(env, Zeros(), step_timeout=0.2)
        summary = trainer.run(episodes=3)
    finally:
        release.set()
    assert summary.status is RunStatus.TIMED_OUT
    assert summary.episodes == 1
    assert isinstance(summary.exceptions[0].error, StepTimeout)


def test_a_timeout_with_a_factory_rebuilds_the_env_and_goes_on():
    release = threading.Event()
    built = []

    def factory():
        env = mutants.HangsInStep()
        env.release = release
        built.append(env)
        return env

    try:
        trainer = Trainer(factory, Zeros(), step_timeout=0.2, validation="collect")
        summary = trainer.run(episodes=2)
    finally:
        release.set()
    assert summary.status is RunStatus.COMPLETED
    assert len(built) == 3  # the first, then one per timeout
    assert trainer.env is built[-1]


@pytest.mark.parametrize("change", ["agents", "spaces"])
def test_a_factory_that_rebuilds_an_env_unlike_the_first_ends_the_run_saying_how(change):
    # the agents were made for the first env's ids and spaces: a rebuilt env with others would
    # go on silently (fewer agents) or fail far from the cause
    release = threading.Event()
    built = []

    def factory():
        env = mutants.HangsInStep()
        env.release = release
        if built and change == "agents":
            env.possible_agents = env.possible_agents[:2]
        elif built:
            env.action_space = lambda agent: gymnasium.spaces.Discrete(5)
        built.append(env)
        return env

    try:
        trainer = Trainer(factory, Zeros(), step_timeout=0.2, validation=None)
        summary = trainer.run(episodes=3, raise_on_failure=False)
    finally:
        release.set()
    assert summary.status is RunStatus.FAILED
    assert summary.episodes == 1  # the timed-out one; the rebuilt env never ran
    assert len(built) == 2
    (error,) = [i.error for i in summary.exceptions if isinstance(i.error, LoadError)]
    assert "the env factory built an env unlike the first one" in str(error)
    if change == "agents":
        assert "possible agents ['agent_0', 'agent_1'] where the first env had" in str(error)
    else:
        assert "action space Discrete(5) for 'agent_0' where the first env had Discrete(3)" in str(
            error
        )
    assert [f.clause for f in summary.findings].count("EXC-1") == 1


def _queues() -> int:
    return sum(1 for o in gc.get_objects() if type(o) is queue.SimpleQueue)


def _workers() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "marlspec-env-call" and t.is_alive()]


def test_no_env_call_worker_outlives_a_run_or_an_unclosed_trainer():
    before = _workers()  # abandoned workers of other tests still stuck are not this test's
    trainer = Trainer(ReferenceEnv(), Zeros(), step_timeout=5.0)
    trainer.run(episodes=2, seed=0)  # never closed
    assert [t for t in _workers() if t not in before] == []

    built = Trainer(ReferenceEnv, Zeros(), step_timeout=5.0)  # the factory ran on a worker
    assert [t for t in _workers() if t not in before]
    del built  # dropped unclosed and unrun: its worker is let go with it
    # a trainer run many times keeps nothing per run (each run's worker and queue let go once)
    many = Trainer(ReferenceEnv(), Zeros(), step_timeout=5.0)
    many.run(episodes=1, seed=0)
    gc.collect()
    queues = _queues()
    for _ in range(20):
        many.run(episodes=1, seed=0)
    gc.collect()
    assert _queues() <= queues
    gc.collect()
    deadline = time.monotonic() + 5.0
    while [t for t in _workers() if t not in before] and time.monotonic() < deadline:
        time.sleep(0.01)
    assert [t for t in _workers() if t not in before] == []


def test_strict_violation_keeps_the_bad_transition_away_from_agents():
    seen = []

    class Learner(Zeros):
        def after_step(self, data):
            seen.append(data.step)

    trainer = Trainer(mutants.NanReward, Learner())
    with pytest.raises(ContractViolation):
        trainer.run(episodes=1)
    assert seen == []  # the NaN arrives at step 0 and the validator runs first


def test_the_same_seed_gives_the_same_event_and_data_digest():
    def digest(seed):
        d = EventDigest(data=True)
        with Trainer(RendezvousEnv, RandomAgent(), [d]) as trainer:
            trainer.run(episodes=3, seed=seed)
        return d.hexdigest

    assert digest(5) == digest(5)
    assert digest(5) != digest(6)


def test_observations_in_a_transition_are_read_only_copies():
    spy = Spy()
    with Trainer(ReferenceEnv, Zeros(), [spy]) as trainer:
        trainer.run(episodes=1)
    obs = spy.steps[0].next_observations["agent_0"]
    assert isinstance(obs, np.ndarray)
    with pytest.raises(ValueError, match="read-only"):
        obs[0] = 1.0
    with pytest.raises(TypeError):
        spy.steps[0].rewards["agent_0"] = 5.0  # type: ignore[index]
    assert spy.steps[1].observations["agent_0"] is spy.steps[0].next_observations["agent_0"]


def test_state_and_next_state_are_carried_when_the_env_has_state():
    spy = Spy()
    with Trainer(ReferenceEnv, Zeros(), [spy]) as trainer:
        trainer.run(episodes=1)
    first, second = spy.steps[:2]
    assert first.state is not None
    np.testing.assert_array_equal(first.next_state, second.state)


def test_a_trainer_with_validators_can_run_twice():
    with Trainer(ReferenceEnv, Zeros()) as trainer:
        first = trainer.run(episodes=1, seed=0)
        second = trainer.run(episodes=1, seed=0)
    assert first.ok
    assert second.ok
