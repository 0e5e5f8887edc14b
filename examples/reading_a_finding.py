"""Reading a finding: collect mode, strict mode, and the JSON report of check-trace."""

import contextlib
import io
import json
import math
import tempfile
from pathlib import Path

from marlspec import ContractViolation, RandomAgent, Trainer, check_trace
from marlspec.cli import main
from marlspec.envs.rendezvous import RendezvousEnv


class Sloppy(RendezvousEnv):
    """Two bugs: a shared entry in the per-agent infos, and a NaN reward at step 2."""

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = super().step(actions)
        infos["__all__"] = {}  # API-6 (SHOULD): not an agent id
        if self._t == 3:
            rewards["agent_0"] = math.nan  # TC-5 (MUST): rewards are finite
        return observations, rewards, terminations, truncations, infos


# Collect mode: the run goes on and every finding is kept.
with Trainer(Sloppy, RandomAgent(seed=0), validation="collect", max_steps=4) as trainer:
    summary = trainer.run(episodes=1, seed=0)
print(f"collect: {len(summary.violations)} violation(s), {len(summary.warnings)} warning(s)")
finding = summary.violations[0]
print(f"  {finding.clause} {finding.level} {finding.spec.title!r} at {finding.where()}")
print(f"  {finding}")

# Strict mode (the default): the first MUST finding raises ContractViolation.
with Trainer(Sloppy, RandomAgent(seed=0), max_steps=4) as trainer:
    try:
        trainer.run(episodes=1, seed=0)
    except ContractViolation as err:
        print(
            f"strict: ContractViolation {err.clause}, findings {[f.clause for f in err.findings]}"
        )

# A trace that skips a step index, checked as a file, then through the CLI.
lines = [
    {"event": "on_train_start", "episode": None, "step": None},
    {"event": "on_episode_start", "episode": 0, "step": None},
    {"event": "on_reset", "episode": 0, "step": None},
    {"event": "before_step", "episode": 0, "step": 1},
    {"event": "after_step", "episode": 0, "step": 1},
    {"event": "on_episode_end", "episode": 0, "step": None},
    {"event": "on_flush", "episode": 0, "step": None},
    {"event": "on_train_end", "episode": None, "step": None},
]
with tempfile.TemporaryDirectory() as tmp:
    path = Path(tmp) / "trace.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))

    report = check_trace(path)
    violation = report.to_json()["violations"][0]
    print(f"check_trace: {report.verdict}, {violation['clause']} at line {violation['line']}")

    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main(["check-trace", str(path), "--json", "-"])
    printed = json.loads(stdout.getvalue())
    print(f"marlspec check-trace exit code: {code}, verdict: {printed['verdict']}")
    print(f"report keys: {sorted(printed)}")
