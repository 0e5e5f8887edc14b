"""Record a live ROS 2 run with its raw topics, then replay the one bag two ways.

The built-in sim (3 robots, 20 Hz, a child process on a ROS domain of its own) runs under the
connector while random agents act. The ``BagRecorder`` is the trainer's callback (the
``/marlspec`` records) and the connector's raw sink (every ``/<robot>/odom`` received and
``/<robot>/cmd_vel`` sent). The bag then replays as the recorded StepData stream (the live
digest) and, from the raw topics alone, with the mapping ``replay_mapping`` writes (the target
rule: a step per target commit of the commands). Needs ``marlspec[ros,bag]``; writes ``run/``
and ``connector.toml`` into the current directory, which must not hold a ``run`` already.

    cd "$(mktemp -d)" && python /path/to/examples/replay/record_ros_run.py
"""

from marlspec import RandomAgent, Trainer
from marlspec.replay import BagRecorder, StepDataDigest, replay_bag
from marlspec.ros import SimConfig, embedded_env, replay_mapping

recorder, digest = BagRecorder("run"), StepDataDigest()  # mcap; storage="sqlite3" on request
sim = SimConfig(robots=3, rate=20.0)
with Trainer(lambda: embedded_env(sim, max_steps=30, raw_sink=recorder),
             RandomAgent(0), [recorder, digest]) as trainer:
    trainer.run(2, seed=0)
with open("connector.toml", "w") as f:
    f.write(replay_mapping(trainer.env.config))

print(f"recorded: {recorder.steps} transitions, {recorder.chunks} chunks")
recorded = replay_bag("run")
same = recorded.digest == digest.hexdigest
print(f"recorded stream: {recorded.transitions} transitions, same digest: {same}")
raw = replay_bag("run", "connector.toml")
print(f"raw topics: {raw.transitions} transitions, {len(raw.findings)} findings")
