"""The StepData digest: the same bytes as the canonical encoding, paid for once, no extras read."""

from __future__ import annotations

import dataclasses
import hashlib
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from replay_bags import pose2d, write_bag, write_odometry

from marlspec import Needs, Trainer
from marlspec.contracts.frozen import EMPTY, ReadOnlyDict
from marlspec.contracts.records import StepData
from marlspec.replay import LoggedActionAgent, RosbagReplayEnv, StepDataDigest
from marlspec.replay.codec import encode
from marlspec.replay.digest import step_key
from marlspec.replay.mapping import parse_mapping

ROOT = Path(__file__).resolve().parent.parent


def _plain_digest(records: list[StepData]) -> str:
    """The definition: SHA-256 over encode(step_key(data)) of each record, in order."""
    digest = hashlib.sha256()
    for data in records:
        digest.update(encode(step_key(data)))
    return digest.hexdigest()


_flag = st.one_of(st.booleans(), st.integers(0, 1), st.sampled_from([np.bool_(True), None]))
_info = st.one_of(st.just(EMPTY), st.just({}), st.dictionaries(st.just("k"), st.integers(0, 1)))


def _step(episode: int, step: int, flags: list[Any], infos: list[Any]) -> StepData:
    agents = ("a", "b")[: len(flags)]
    obs = ReadOnlyDict({a: np.arange(3.0) + step for a in agents})
    return StepData(
        episode=episode,
        step=step,
        agents=agents,
        observations=obs,
        actions=ReadOnlyDict(dict.fromkeys(agents, 0)),
        rewards=ReadOnlyDict(dict.fromkeys(agents, 0.5)),
        terminations=ReadOnlyDict(dict(zip(agents, flags, strict=False))),
        truncations=ReadOnlyDict(dict(zip(agents, reversed(flags), strict=False))),
        infos=ReadOnlyDict(dict(zip(agents, infos, strict=False))),
        next_observations=obs,
        next_agents=agents,
        state=None,
        next_state=None,
    )


def _varied(
    records: list[StepData], episodes: list[Any], share: list[bool], leave: list[bool]
) -> list[StepData]:
    """The records with drawn episode indices (equal ints are not always the same object),
    the previous record's very infos object now and then, and agents that leave."""
    out: list[StepData] = []
    for data, episode, same, gone in zip(records, episodes, share, leave, strict=False):
        # a new int object past 256; a numpy int equals an int but encodes otherwise
        change: dict[str, Any] = {
            "episode": episode if type(episode) is not int else int(str(episode))
        }
        if same and out:
            change["infos"] = out[-1].infos
        if gone:
            change["next_agents"] = data.agents[1:]
        out.append(dataclasses.replace(data, **change))
    return out


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.lists(_flag, min_size=1, max_size=2), st.lists(_info, min_size=2, max_size=2)),
        min_size=1,
        max_size=6,
    ),
    st.lists(st.sampled_from([0, 1, 300, 301, 2**40, np.int64(0)]), min_size=6, max_size=6),
    st.lists(st.booleans(), min_size=6, max_size=6),
    st.lists(st.booleans(), min_size=6, max_size=6),
)
def test_the_digest_equals_the_plain_encoding_whatever_the_flag_types(
    steps: list[Any], episodes: list[Any], share: list[bool], leave: list[bool]
) -> None:
    # True and 1 compare equal but encode differently: the flag memo must never conflate them;
    # what the digest reuses by identity (episode, infos, agents) must encode as it did
    records = _varied(
        [_step(0, i, flags, infos) for i, (flags, infos) in enumerate(steps)],
        episodes,
        share,
        leave,
    )
    digest = StepDataDigest()
    for data in records:
        digest.update(data)
    assert digest.hexdigest == _plain_digest(records)
    assert digest.parts["terminations"] == encode(records[-1].terminations)


def test_true_and_one_in_the_flags_give_different_digests() -> None:
    one, true = StepDataDigest(), StepDataDigest()
    one.update(_step(0, 0, [1], [EMPTY]))
    true.update(_step(0, 0, [True], [EMPTY]))
    assert one.hexdigest != true.hexdigest


class _CountingReplayEnv(RosbagReplayEnv):
    extras_calls = 0

    def marlspec_extras(self) -> Any:
        type(self).extras_calls += 1
        return super().marlspec_extras()


def test_a_replay_that_only_digests_never_asks_the_env_for_extras(tmp_path: Path) -> None:
    bag = write_bag(
        tmp_path / "bag",
        [
            ("/pose", "geometry_msgs/msg/Pose2D", 10_000_000 * (i + 1), pose2d(i, 0))
            for i in range(8)
        ],
    )
    mapping = parse_mapping(
        {
            "step": {"rule": "driver", "topic": "/pose"},
            "agents": {"r": {"observation": [{"topic": "/pose", "fields": ["x", "y"]}]}},
        },
        "m",
    )
    env = _CountingReplayEnv(bag, mapping)
    digest = StepDataDigest()
    trainer = Trainer(env, LoggedActionAgent(env), [digest], validation=None)
    assert trainer.needs & Needs.EXTRAS == Needs.NONE
    trainer.run(env.num_episodes, seed=0)
    assert digest.count == env.num_steps
    assert _CountingReplayEnv.extras_calls == 0


def test_a_bag_that_defines_its_types_replays_without_loading_a_rosbags_store(
    tmp_path: Path,
) -> None:
    bag = tmp_path / "odom"
    write_odometry(bag, "mcap", seconds=0.5)
    code = (
        "import sys\n"
        "from marlspec.replay import replay_bag\n"
        f"result = replay_bag({str(bag)!r}, {str(ROOT / 'examples/replay/odometry.toml')!r})\n"
        "assert result.transitions > 0 and not result.findings, result.findings\n"
        "print(sorted(m for m in sys.modules if m.startswith('rosbags.typesys.stores.')))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert done.stdout.strip() == "['rosbags.typesys.stores.empty']", done.stdout


def test_the_logged_action_agent_alone_makes_the_trainer_capture_nothing(tmp_path: Path) -> None:
    bag = write_bag(
        tmp_path / "bag",
        [
            ("/pose", "geometry_msgs/msg/Pose2D", 10_000_000 * (i + 1), pose2d(i, 0))
            for i in range(4)
        ],
    )
    mapping = parse_mapping(
        {
            "step": {"rule": "driver", "topic": "/pose"},
            "agents": {"r": {"observation": [{"topic": "/pose", "fields": ["x"]}]}},
        },
        "m",
    )
    env = _CountingReplayEnv(bag, mapping)
    before = _CountingReplayEnv.extras_calls
    trainer = Trainer(env, LoggedActionAgent(env), validation=None)
    assert trainer.needs == Needs.NONE
    assert trainer.run(env.num_episodes, seed=0).steps == env.num_steps
    assert _CountingReplayEnv.extras_calls == before
