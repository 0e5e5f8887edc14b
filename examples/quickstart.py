"""Quickstart: random agents on the bundled env, every validator on, trace recorded and checked."""

import tempfile
from pathlib import Path

from marlspec import EventDigest, RandomAgent, TraceRecorder, Trainer, check_trace
from marlspec.envs.rendezvous import RendezvousEnv

with tempfile.TemporaryDirectory() as tmp:
    trace = Path(tmp) / "trace.jsonl"
    digest = EventDigest(data=True)
    with Trainer(RendezvousEnv, RandomAgent(seed=0), [TraceRecorder(trace), digest]) as trainer:
        summary = trainer.run(episodes=3, seed=0)

    print(f"status: {summary.status}, episodes: {summary.episodes}, steps: {summary.steps}")
    print(f"findings: {len(summary.findings)}")
    returns = {agent: round(total, 2) for agent, total in summary.returns[0].items()}
    print(f"returns of episode 0: {returns}")
    print(f"event digest: {digest.hexdigest[:16]}")

    report = check_trace(trace)
    print(f"check-trace verdict: {report.verdict} ({report.meta['events']} events)")
