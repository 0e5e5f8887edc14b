"""Recorded runs replay to the same StepData stream, in either storage, even after SIGKILL."""

from __future__ import annotations

import dataclasses
import os
import select
import signal
import subprocess
import sys
import threading
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from replay_bags import record_run, to_storage
from rosbags.rosbag2 import Reader

from marlspec import RandomAgent, Trainer
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.replay import (
    BagRecorder,
    EpisodeCut,
    ReplayError,
    RosbagReplayEnv,
    StepDataDigest,
    replay_bag,
)
from marlspec.replay.mapping import RecordedRunMapping


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_recorded_run_replays_to_the_same_stepdata_digest(tmp_path, storage):
    summary, digest, recorder = record_run(tmp_path / "run", storage=storage)
    assert summary.ok
    result = replay_bag(tmp_path / "run")
    assert result.findings == ()
    assert result.kind == "recorded"
    assert result.storage == storage
    assert result.transitions == summary.steps == recorder.steps
    assert result.episodes == 3
    assert result.digest == digest.hexdigest
    files = sorted((tmp_path / "run").glob(f"*.{'mcap' if storage == 'mcap' else 'db3'}"))
    assert len(files) == recorder.chunks > 3  # the header chunk, chunks inside episodes, flushes


def test_a_recording_converted_to_the_other_storage_replays_alike(tmp_path):
    _, digest, _ = record_run(tmp_path / "run", storage="mcap")
    copy = to_storage(tmp_path / "run", tmp_path / "copy", "sqlite3")
    result = replay_bag(copy)
    assert result.storage == "sqlite3"
    assert result.findings == ()  # its checkpoints (BAG-7) still hold
    assert result.digest == digest.hexdigest


def test_the_recording_is_a_plain_split_rosbag2_bag(tmp_path):
    _, _, recorder = record_run(tmp_path / "run", episodes=2)
    with Reader(tmp_path / "run") as reader:
        topics = reader.topics
        assert topics["/marlspec/step"].msgcount == recorder.steps
        assert topics["/marlspec/reset"].msgcount == 2
        assert topics["/marlspec/run"].msgcount == 1
        assert reader.message_count == sum(1 for _ in reader.messages())
        stamps = [t for _, t, _ in reader.messages()]
    assert stamps == sorted(stamps)


def test_episodes_the_trainer_cut_replay_exactly(tmp_path):
    summary, digest, _ = record_run(tmp_path / "run", episodes=4, max_steps=7)
    assert summary.steps == 28
    result = replay_bag(tmp_path / "run")
    assert result.digest == digest.hexdigest
    assert result.transitions == 28
    assert result.findings == ()


def test_without_exact_a_cut_episode_ends_with_a_truncation(tmp_path):
    record_run(tmp_path / "run", episodes=2, max_steps=5)
    env = RosbagReplayEnv(tmp_path / "run", RecordedRunMapping())
    env.reset(seed=0)
    for step in range(5):
        _, _, _, truncs, _ = env.step(dict(env.logged_actions()))
        assert all(truncs.values()) is (step == 4)
    assert env.agents == []
    exact = RosbagReplayEnv(tmp_path / "run", RecordedRunMapping(), exact=True)
    exact.reset(seed=0)
    for _ in range(5):
        exact.step(dict(exact.logged_actions()))
    with pytest.raises(EpisodeCut, match="step_limit"):
        exact.step({})


class FailsAt(RendezvousEnv):
    """Raises in ``step`` at one (episode, step)."""

    def __init__(self, episode: int, step: int, error: type[Exception] = RuntimeError) -> None:
        super().__init__(max_cycles=30)
        self.at = (episode, step)
        self.error = error
        self.episode = -1

    def reset(self, seed=None, options=None):
        self.episode += 1
        return super().reset(seed=seed, options=options)

    def step(self, actions):
        if (self.episode, self._t) == self.at:
            raise self.error("the simulator fell over")
        return super().step(actions)


def test_a_trainer_failure_leaves_a_complete_readable_recording(tmp_path):
    summary, digest, _ = record_run(tmp_path / "run", env=FailsAt(1, 4))
    assert summary.status == "failed"
    result = replay_bag(tmp_path / "run")
    assert result.findings == ()  # the run ended with on_train_end: complete, nothing altered
    assert result.transitions == summary.steps
    assert result.digest == digest.hexdigest


def test_a_recoverable_failure_mid_run_replays_with_the_later_episodes(tmp_path):
    from marlspec.errors import StepTimeout

    failed: list[bool] = []

    class TimesOutOnce(RendezvousEnv):
        def step(self, actions):
            if self._t == 3 and not failed:
                failed.append(True)
                raise StepTimeout("step", 1.0)
            return super().step(actions)

    factory = lambda: TimesOutOnce(max_cycles=30)  # noqa: E731 - the trainer rebuilds from it
    summary, digest, _ = record_run(tmp_path / "run", episodes=3, env=factory)
    assert summary.episodes == 3  # episode 0 timed out at step 3; the env was rebuilt
    assert summary.exceptions[0].origin_step == 3
    result = replay_bag(tmp_path / "run")
    assert result.findings == ()
    assert result.digest == digest.hexdigest
    assert result.transitions == summary.steps


class DictEnv(ParallelEnv):
    """Dict observations, MultiDiscrete actions, infos with arrays: the codec end to end."""

    metadata = {"name": "dict_env_v0", "render_modes": []}  # noqa: RUF012
    possible_agents = ["a", "b"]  # noqa: RUF012

    def __init__(self) -> None:
        self.agents = []
        self._obs = spaces.Dict(
            {"pos": spaces.Box(-5, 5, (2,), np.float32), "mode": spaces.Discrete(3)}
        )
        self._act = spaces.MultiDiscrete([3, 2])
        self.t = 0

    def observation_space(self, agent):
        return self._obs

    def action_space(self, agent):
        return self._act

    def _o(self, i):
        return {"pos": np.array([self.t, i], np.float32), "mode": self.t % 3}

    def reset(self, seed=None, options=None):
        self.agents, self.t = list(self.possible_agents), 0
        return {a: self._o(i) for i, a in enumerate(self.agents)}, {
            a: {"note": "start"} for a in self.agents
        }

    def step(self, actions):
        self.t += 1
        done = self.t >= 4
        obs = {a: self._o(i) for i, a in enumerate(self.agents)}
        rewards = {a: np.float32(actions[a][0]) for a in self.agents}
        infos = {a: {"mask": np.array([1, 0, 1], np.int8), "t": self.t} for a in self.agents}
        agents = list(self.agents)
        self.agents = [] if done else agents
        return obs, rewards, dict.fromkeys(agents, False), dict.fromkeys(agents, done), infos


def test_structured_values_and_numpy_rewards_round_trip(tmp_path):
    summary, digest, _ = record_run(tmp_path / "run", env=DictEnv(), episodes=2)
    assert summary.ok
    result = replay_bag(tmp_path / "run")
    assert result.findings == ()
    assert result.digest == digest.hexdigest
    env = RosbagReplayEnv(tmp_path / "run", RecordedRunMapping())
    assert env.observation_space("a") == DictEnv().observation_space("a")
    env.reset(seed=0)
    _, rewards, _, _, infos = env.step(dict(env.logged_actions()))
    assert type(rewards["a"]) is np.float32
    assert infos["b"]["mask"].dtype == np.int8


def test_a_gymnasium_env_recording_replays(tmp_path):
    env = gymnasium.make("CartPole-v1")
    summary, digest, _ = record_run(tmp_path / "run", env=env, episodes=2)
    assert summary.ok
    result = replay_bag(tmp_path / "run")
    assert result.findings == ()
    assert result.digest == digest.hexdigest


def test_a_recording_of_an_env_with_state_offers_state_and_only_then(tmp_path):
    from marlspec.envs.base import offers_state

    record_run(tmp_path / "run", episodes=1)
    env = RosbagReplayEnv(tmp_path / "run", RecordedRunMapping())
    assert offers_state(env)
    env.reset(seed=0)
    assert env.state().shape == (6,)  # RendezvousEnv: every agent's position
    record_run(tmp_path / "gym", env=gymnasium.make("CartPole-v1"), episodes=1)
    assert not offers_state(RosbagReplayEnv(tmp_path / "gym", RecordedRunMapping()))


def test_an_aec_recording_is_refused_with_one_line(tmp_path):
    from pettingzoo.classic import tictactoe_v3

    record_run(tmp_path / "run", env=tictactoe_v3.env(), episodes=1)
    with pytest.raises(ReplayError, match="AEC env"):
        replay_bag(tmp_path / "run")


def test_raw_topics_are_recorded_next_to_the_run_and_replay_by_topic_mapping(tmp_path):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    pose = store.types["geometry_msgs/msg/Pose2D"]
    recorder = BagRecorder(tmp_path / "run", chunk_steps=8)
    recorder.add_topic("/robot/pose", "geometry_msgs/msg/Pose2D")
    stop = threading.Event()
    sent = []

    class Publisher:
        """Publishes from another thread while the trainer steps, like a ROS executor."""

        def on_train_start(self, data: Any) -> None:
            def run() -> None:
                k = 0
                while not stop.is_set() and k < 200:
                    data = bytes(
                        store.serialize_cdr(pose(x=float(k), y=0.0, theta=0.0), pose.__msgtype__)
                    )
                    recorder.write_raw("/robot/pose", recorder.now(), data)
                    sent.append(k)
                    k += 1
                    stop.wait(0.0005)

            self.thread = threading.Thread(target=run)
            self.thread.start()

        def on_train_end(self, data: Any) -> None:
            stop.set()
            self.thread.join(timeout=10)

    publisher = Publisher()
    Trainer(RendezvousEnv(max_cycles=30), RandomAgent(0), [publisher, recorder]).run(2, seed=0)
    with Reader(tmp_path / "run") as reader:
        recorded = reader.topics["/robot/pose"].msgcount
    assert recorded + recorder.dropped == len(sent)
    assert recorded > 0
    mapping = tmp_path / "m.toml"
    mapping.write_text(
        "[step]\nrule='driver'\ntopic='/robot/pose'\n[agents.robot]\n"
        "[[agents.robot.observation]]\ntopic='/robot/pose'\nfields=['x']\n",
        encoding="utf-8",
    )
    result = replay_bag(tmp_path / "run", mapping)
    assert result.findings == ()
    assert result.transitions == recorded - 1
    assert replay_bag(tmp_path / "run").findings == ()  # the run itself still replays


def test_a_recorder_records_one_run_into_a_new_directory(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(ReplayError, match="exists"):
        BagRecorder(tmp_path / "taken")
    with pytest.raises(ReplayError, match="storage must be"):
        BagRecorder(tmp_path / "x", storage="rosbag1")
    recorder = BagRecorder(tmp_path / "once")
    trainer = Trainer(RendezvousEnv(max_cycles=5), RandomAgent(0), [recorder])
    trainer.run(1, seed=0)
    second = trainer.run(1, seed=0, raise_on_failure=False)
    assert [f.clause for f in second.findings] == ["EXC-3"]


CHILD = """
import sys, threading
from marlspec import RandomAgent, Trainer
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.replay import BagRecorder

class Hangs(RendezvousEnv):
    episode = -1

    def reset(self, seed=None, options=None):
        self.episode += 1
        return super().reset(seed=seed, options=options)

    def step(self, actions):
        if (self.episode, self._t) == (1, 13):
            print("READY", flush=True)  # steps 10..12 are recorded but not yet in a chunk
            threading.Event().wait()
        return super().step(actions)

recorder = BagRecorder(sys.argv[1], storage=sys.argv[2], chunk_steps=5)
Trainer(Hangs(max_cycles=30), RandomAgent(0), [recorder]).run(3, seed=0)
"""


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_run_killed_with_sigkill_replays_up_to_its_last_complete_chunk(tmp_path, storage):
    child = tmp_path / "child.py"
    child.write_text(CHILD, encoding="utf-8")
    bag = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(child), str(bag), storage],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready, "the child never reached the hang"
        assert proc.stdout.readline().strip() == "READY"
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()

    digests: list[str] = []
    digest = StepDataDigest()

    class Each:
        def after_step(self, data: Any) -> None:
            digests.append(digest.hexdigest)

    Trainer(RendezvousEnv(max_cycles=30), RandomAgent(0), [digest, Each()]).run(2, seed=0)
    # the same seeds in-process: episode 0 whole, then episode 1's first 10 steps (two chunks)
    expected = Trainer(RendezvousEnv(max_cycles=30), RandomAgent(0)).run(1, seed=0).steps + 10

    (bag / ".leftover.mcap.tmp").mkdir()  # what a kill during a chunk write would leave
    result = replay_bag(bag)
    assert [f.clause for f in result.findings] == ["BAG-8"]
    assert result.report().passed  # a SHOULD: a warning
    assert result.transitions == expected
    assert result.digest == digests[expected - 1]


@dataclasses.dataclass(frozen=True)
class Commits:
    """Stands in for the ROS connector's commit indices in StepData extras."""

    applied: dict[str, int]


class CommittingEnv(RendezvousEnv):
    def marlspec_extras(self):
        return (Commits({a: self._t for a in self.possible_agents}),)


def test_the_extras_of_each_record_come_back_as_plain_values(tmp_path):
    seen: list[Any] = []

    class Keep:
        def after_step(self, data: Any) -> None:
            seen.append(data.extras[Commits].applied)

    record_run(tmp_path / "run", env=CommittingEnv(max_cycles=10), episodes=1, callbacks=[Keep()])
    env = RosbagReplayEnv(tmp_path / "run", RecordedRunMapping())
    env.reset(seed=0)
    name = f"{Commits.__module__}.{Commits.__qualname__}"
    assert env.marlspec_extras()[0].recorded_extras == {
        name: {"applied": dict.fromkeys(env.possible_agents, 0)}
    }
    replayed = []
    while env.agents:
        env.step(dict(env.logged_actions()))
        replayed.append(env.marlspec_extras()[0].recorded_extras[name]["applied"])
    assert replayed == seen


def test_a_chunk_that_fails_to_write_is_written_with_the_next_one(tmp_path, monkeypatch):
    from marlspec.replay import storage

    real = storage.os.replace
    calls = {"n": 0}

    def flaky(src, dst):
        calls["n"] += 1
        if calls["n"] == 3:  # the third storage file: a disk hiccup
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(storage.os, "replace", flaky)
    summary, digest, _ = record_run(tmp_path / "run", episodes=2, chunk_steps=8)
    assert [f.clause for f in summary.findings] == ["EXC-3"]  # the recorder's hook raised
    result = replay_bag(tmp_path / "run")
    assert result.findings == ()  # every record made it into a later chunk
    assert result.digest == digest.hexdigest
    assert result.transitions == summary.steps
