"""Record a training run into a rosbag2 bag, replay it, and check it is the same run.

Random agents play the bundled RendezvousEnv for three seeded episodes while a ``BagRecorder``
writes the run (mcap, chunk by chunk) and a ``StepDataDigest`` hashes every transition. The bag
is then replayed through the trainer with every validator (logged-action mode), copied into
sqlite3 storage with rosbags' own converter and replayed again: all three digests agree.

    python examples/replay/record_and_replay.py [WORKDIR]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from rosbags.convert.converter import convert

from marlspec import RandomAgent, Trainer
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.replay import BagRecorder, StepDataDigest, replay_bag


def main(workdir: Path) -> None:
    bag = workdir / "rendezvous_run"
    recorder = BagRecorder(bag, storage="mcap", chunk_steps=32)
    digest = StepDataDigest()
    summary = Trainer(RendezvousEnv(), RandomAgent(seed=7), [recorder, digest]).run(3, seed=7)
    print(f"recorded: {summary.steps} transitions in {recorder.chunks} chunks")

    replayed = replay_bag(bag)  # a marlspec recording needs no mapping
    print(f"replayed: {replayed.transitions} transitions, verdict {replayed.report().verdict}")
    print(f"same StepData stream: {replayed.digest == digest.hexdigest}")

    copy = workdir / "rendezvous_run_sqlite3"
    convert([bag], copy, "sqlite3", 9, None, "file", None, None, [], [], [], [])
    again = replay_bag(copy)
    print(f"sqlite3 copy replays alike: {again.storage}, {again.digest == digest.hexdigest}")


if __name__ == "__main__":
    if len(sys.argv) > 1:
        main(Path(sys.argv[1]))
    else:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
