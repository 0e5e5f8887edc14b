"""QMIX's ``process`` placement: the learner in a process of its own, supervised.

Each test starts a real learner process (``python -m marlspec.agents.qmix_serve``); hostile
learners are real ``QMIXUpdater`` subclasses written as files in ``tmp_path``, which the learner
process imports by name.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import signal
import textwrap
import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

import torch
from test_qmix import SMALL, spec_of

from marlspec import Trainer
from marlspec.agents.qmix import QMIX, LearnerDied, LearnerFailed, QMIXConfig
from marlspec.agents.qmix_nets import AgentNetwork, acting_copy
from marlspec.agents.qmix_shared import SharedActingParams
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.trainer.hooks import Callback

pytestmark = pytest.mark.timeout(120)

PROCESS = dataclasses.replace(SMALL, learner="process", learner_threads=1)


def learner_processes() -> list[int]:
    """Live children of this process running the QMIX learner module."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except (OSError, IndexError):
            continue
        mine = fields[1] == str(os.getpid()) and fields[0] != "Z"
        if mine and b"marlspec.agents.qmix_serve" in cmdline:
            found.append(int(stat.parent.name))
    return found


def sender_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "qmix-learner-sender" and t.is_alive()]


def hostile(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, body: str) -> type[QMIX]:
    """A QMIX whose updater (in ``tmp_path/name.py``) runs ``body`` in its update."""
    (tmp_path / f"{name}.py").write_text(
        textwrap.dedent(
            f"""
            import os
            from marlspec.agents.qmix import QMIX, QMIXUpdater

            class Updater(QMIXUpdater):
                def update(self, episodes, episodes_seen):
                    {body}

            class Agent(QMIX):
                updater_class = Updater
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))  # the learner process gets the same sys.path
    module = __import__(name)
    agent_class: type[QMIX] = module.Agent
    return agent_class


def run(agent: QMIX, episodes: int = 3, *callbacks: Callback):
    agent.learner.launch()  # requests made while it imports torch are dropped: let it start
    agent.learner.wait_ready()
    with Trainer(lambda: RendezvousEnv(max_cycles=10), agent, list(callbacks)) as trainer:
        return trainer.run(episodes=episodes, seed=3, raise_on_failure=False)


def test_the_process_learner_learns_publishes_and_leaves_nothing_running():
    agent = QMIX(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    summary = run(agent)
    assert not summary.exceptions
    assert agent.updates >= 1
    assert agent.version == agent.updates  # each update published through shared memory
    assert agent.pending_work() == 0
    assert not agent.deterministic
    assert agent.learner.pid is None  # AG-6: joined in on_train_end
    # acting reads what the learner process published last: the learning state it handed back
    published, final = agent.acting.state(), acting_copy(agent.updater.agent_net)
    assert published.keys() == final.keys()
    for name, array in final.items():
        np.testing.assert_array_equal(published[name], array)
    assert learner_processes() == []
    assert sender_threads() == []
    # the learning state came back from the process: saved, reloaded, the same parameters
    clone = QMIX(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    clone.load_state_dict(agent.state_dict())
    assert clone.parameter_hash() == agent.parameter_hash()
    assert clone.version == agent.version


def test_an_error_in_the_learner_process_surfaces_with_its_type(tmp_path, monkeypatch):
    agent_class = hostile(tmp_path, monkeypatch, "broken_update", 'raise KeyError("no batch")')
    agent = agent_class(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    summary = run(agent)
    errors = [info.error for info in summary.exceptions]
    assert errors
    assert isinstance(errors[0], LearnerFailed)
    assert isinstance(errors[0].__cause__, KeyError)
    assert learner_processes() == []
    assert sender_threads() == []


def test_a_learner_process_that_exits_surfaces_as_learner_died(tmp_path, monkeypatch):
    agent_class = hostile(tmp_path, monkeypatch, "dying_update", "os._exit(7)")
    agent = agent_class(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    summary = run(agent)
    errors = [info.error for info in summary.exceptions]
    assert errors
    assert isinstance(errors[0], LearnerFailed)
    cause = errors[0].__cause__
    assert isinstance(cause, LearnerDied)
    assert cause.returncode == 7
    assert learner_processes() == []
    assert sender_threads() == []


class KillLearner(Callback):
    """Kills the agent's learner process (SIGKILL) at one step of episode 1."""

    def __init__(self, agent: QMIX) -> None:
        self.agent = agent

    def after_step(self, data) -> None:
        if data.episode == 1 and data.step == 2 and self.agent.learner.pid is not None:
            os.kill(self.agent.learner.pid, signal.SIGKILL)


def test_a_killed_learner_process_surfaces_as_learner_died_not_a_hang():
    agent = QMIX(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    summary = run(agent, 3, KillLearner(agent))
    errors = [info.error for info in summary.exceptions]
    assert errors
    assert isinstance(errors[0], LearnerFailed)
    cause = errors[0].__cause__
    assert isinstance(cause, LearnerDied)
    assert cause.returncode == -signal.SIGKILL
    assert learner_processes() == []
    assert sender_threads() == []


class Interrupt(Callback):
    """Ctrl-C in the middle of episode 1."""

    def after_step(self, data) -> None:
        if data.episode == 1 and data.step == 3:
            raise KeyboardInterrupt


def test_ctrl_c_stops_the_learner_process_with_the_run():
    agent = QMIX(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    with pytest.raises(KeyboardInterrupt):
        run(agent, 3, Interrupt())
    assert agent.learner.pid is None
    assert learner_processes() == []
    assert sender_threads() == []


def test_an_agent_dropped_without_on_train_end_takes_its_learner_process_with_it():
    agent = QMIX(spec_of(RendezvousEnv(max_cycles=10)), PROCESS)
    agent.learner.launch()
    assert learner_processes() == [agent.learner.pid]
    del agent
    gc.collect()
    assert learner_processes() == []


def test_the_shared_double_buffer_flips_to_each_published_copy_and_counts_versions():
    torch.manual_seed(0)
    first, second = (AgentNetwork(5, 8, 3, "gru") for _ in range(2))
    shared = SharedActingParams.create(first)
    mapped = SharedActingParams.attach(shared.fd, shared.layout)  # the learner's side
    try:
        assert shared.version == 0
        for version, net in enumerate([second, first, second], start=1):
            mapped.publish(net)
            assert shared.version == version
            with shared.reading() as params:
                for name, array in acting_copy(net).items():
                    np.testing.assert_array_equal(params[name], array)
    finally:
        shared.close()


@pytest.mark.parametrize("nice", [-1, 20])
def test_a_learner_niceness_outside_0_to_19_is_refused(nice):
    with pytest.raises(ValueError, match="learner_nice"):
        QMIXConfig(learner="process", learner_nice=nice)
