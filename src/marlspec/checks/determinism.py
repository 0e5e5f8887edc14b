"""Determinism and seeding (DET clauses): same seed and same actions, same episodes.

:class:`EpisodeRecorder` keeps what an env returned over a run; :func:`compare_recordings`
names the first place two recordings differ; :func:`check_determinism` runs an env several
times through the trainer (fresh instances, a re-seeded instance, another seed) and turns
differences into DET-1, DET-2 and DET-3 findings.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from marlspec.contracts.records import ResetData, StepData
from marlspec.trainer.hooks import Callback

from .compare import values_equal
from .findings import Finding

__all__ = [
    "EpisodeRecorder",
    "Recording",
    "check_determinism",
    "compare_recordings",
    "first_difference",
]

_STEP_FIELDS = (
    "agents",
    "actions",
    "next_observations",
    "rewards",
    "terminations",
    "truncations",
    "infos",
)


@dataclass(slots=True)
class Recording:
    """Per episode: the reset, then every step, as the env returned them."""

    episodes: list[tuple[ResetData, list[StepData]]] = field(default_factory=list)


class EpisodeRecorder(Callback):
    """Records every reset and transition of a run (frozen records, so no copies are needed)."""

    def __init__(self) -> None:
        self.recording = Recording()

    def on_reset(self, data: ResetData) -> None:
        self.recording.episodes.append((data, []))

    def after_step(self, data: StepData) -> None:
        self.recording.episodes[-1][1].append(data)


def _differs(a: Any, b: Any, name: str) -> str | None:
    return None if values_equal(a, b) else name


def first_difference(a: Recording, b: Recording) -> tuple[int, int | None, str] | None:
    """``(episode, step, what)`` of the first difference, ``step`` None for the reset."""
    if len(a.episodes) != len(b.episodes):
        return (min(len(a.episodes), len(b.episodes)), None, "number of episodes")
    for episode, ((reset_a, steps_a), (reset_b, steps_b)) in enumerate(
        zip(a.episodes, b.episodes, strict=True)
    ):
        what = _differs(reset_a.observations, reset_b.observations, "reset observations") or (
            _differs(reset_a.infos, reset_b.infos, "reset infos")
        )
        if what:
            return (episode, None, what)
        for index, (step_a, step_b) in enumerate(zip(steps_a, steps_b, strict=False)):
            for name in _STEP_FIELDS:
                if not values_equal(getattr(step_a, name), getattr(step_b, name)):
                    return (episode, index, name)
        if len(steps_a) != len(steps_b):
            return (episode, min(len(steps_a), len(steps_b)), "episode length")
    return None


def compare_recordings(a: Recording, b: Recording, *, clause: str, how: str) -> list[Finding]:
    """A finding of ``clause`` at the first difference between ``a`` and ``b`` (if any)."""
    diff = first_difference(a, b)
    if diff is None:
        return []
    episode, step, what = diff
    return [Finding(clause, f"{how}: {what} differ", episode=episode, step=step)]


def check_determinism(
    env_factory: Callable[[], Any],
    agent_factory: Callable[[], Any],
    *,
    seed: int = 0,
    episodes: int = 2,
    max_steps: int | None = None,
) -> list[Finding]:
    """Run the env through the trainer four times and compare.

    Runs: a fresh instance A with ``seed``; a fresh instance B with ``seed`` (A vs B: DET-1);
    B again with ``seed`` (DET-2: re-seeding an instance that already ran reproduces); B with
    another seed, which should change something (DET-3, a SHOULD). ``env_factory`` returns an
    env (or an adapter); ``agent_factory`` must return a fresh agent whose actions depend only
    on what it observes and its own seed, so the action script is the same when the env is.

    Raises:
        Whatever a run raises (a crashing env): there is then nothing to compare.
    """
    from marlspec.trainer.trainer import Trainer

    def record(env: Any, run_seed: int) -> Recording:
        recorder = EpisodeRecorder()
        trainer = Trainer(env, agent_factory(), [recorder], validation=None, max_steps=max_steps)
        trainer.run(episodes=episodes, seed=run_seed)
        return recorder.recording

    first = env_factory()
    try:
        a = record(first, seed)
    finally:
        first.close()
    second = env_factory()
    try:
        b = record(second, seed)
        c = record(second, seed)
        d = record(second, seed + 7919)
    finally:
        second.close()
    found = compare_recordings(a, b, clause="DET-1", how=f"two fresh instances, seed {seed}")
    found += compare_recordings(
        b, c, clause="DET-2", how=f"the same instance reset again with seed {seed}"
    )
    if first_difference(b, d) is None:
        found.append(
            Finding(
                "DET-3",
                f"seeds {seed} and {seed + 7919} gave identical episodes; does "
                "reset(seed=...) reach the env's random generator?",
            )
        )
    return found
