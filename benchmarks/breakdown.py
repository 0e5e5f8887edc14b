"""Where a trainer step's time goes: wall time inside the main pieces, per step.

The pieces are the current step loop's (the StepData builder is resolved once per episode and
cannot be wrapped: it is the rest of the trainer's own time).

Run: ``.venv/bin/python benchmarks/breakdown.py`` (part of ``make bench``). Each piece is timed
by wrapping it, which adds a fraction of a microsecond per call, so read the figures as an
attribution of the overhead, not as exact costs. Nested pieces are included in their callers.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_trainer import make_script, trainer_runner

import marlspec.checks.fused as fused_mod
import marlspec.checks.order as order_mod
import marlspec.envs.base as base_mod
import marlspec.envs.parallel as parallel_mod
import marlspec.trainer.acting as acting_mod
import marlspec.trainer.trainer as trainer_mod
from marlspec.envs.rendezvous import RendezvousEnv

TOTALS: dict[str, int] = {}


def timed(owner: Any, name: str, label: str) -> Callable[[], None]:
    original = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter_ns()
        try:
            return original(*args, **kwargs)
        finally:
            TOTALS[label] = TOTALS.get(label, 0) + time.perf_counter_ns() - start

    setattr(owner, name, wrapper)
    return lambda: setattr(owner, name, original)


PIECES = [
    (RendezvousEnv, "step", "env.step (the env itself)"),
    (parallel_mod.ParallelAdapter, "step", "ParallelAdapter.step (env.step included)"),
    (parallel_mod, "freeze_mapping", "  freeze_mapping (obs and infos copies)"),
    (parallel_mod.ParallelAdapter, "_state", "  state() read and copied"),
    (base_mod.IntegrityProbe, "send", "  IntegrityProbe.send (TC-6 copy)"),
    (base_mod.IntegrityProbe, "received", "  IntegrityProbe.received (TC-6, TC-7)"),
    (acting_mod.ActionPath, "ask", "ActionPath.ask (get_action included)"),
    (acting_mod, "_request", "  ActionRequest record"),
    (trainer_mod, "outcome_findings", "outcome_findings (TC-2 before building)"),
    (trainer_mod, "add_returns", "returns"),
    (fused_mod.StepChecks, "after_step", "StepChecks.after_step (TC-1..5, SP-1..4 fused)"),
    (order_mod.EventOrderChecker, "feed", "EventOrderChecker.feed (before and after step)"),
]


def main() -> None:
    env = RendezvousEnv(max_cycles=200)
    script = make_script(list(env.possible_agents), 10, 200, 5, 0)
    for validation in (None, "strict"):
        TOTALS.clear()
        undo = [timed(*piece) for piece in PIECES]
        seconds, steps = trainer_runner(validation)(env, script, 0)
        for restore in reversed(undo):
            restore()
        print(
            f"Trainer(validation={validation!r}): {seconds / steps * 1e6:.1f} us/step "
            f"(timed, over {steps} steps)"
        )
        for _, _, label in PIECES:
            if label in TOTALS:
                print(f"  {TOTALS[label] / steps / 1000:7.2f} us  {label}")
        print()


if __name__ == "__main__":
    main()
