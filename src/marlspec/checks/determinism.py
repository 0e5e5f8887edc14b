"""Determinism and seeding (DET clauses): same seed and same actions, same episodes.

:class:`EpisodeRecorder` keeps what an env returned over a run; :func:`compare_recordings`
names the first place two recordings differ; :func:`check_determinism` runs an env several
times through the trainer (fresh instances, a re-seeded instance, another seed) and turns
differences into DET-1, DET-2 and DET-3 findings. :func:`holds_random_generator` tells an env
that ignores its seed (DET-3) from one with nothing random in it.
"""

from __future__ import annotations

import random
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from marlspec.contracts.records import ResetData, StepData
from marlspec.errors import StepTimeout
from marlspec.trainer.hooks import Callback

from .compare import values_equal
from .findings import Finding

__all__ = [
    "EpisodeRecorder",
    "Recording",
    "check_determinism",
    "compare_recordings",
    "first_difference",
    "holds_random_generator",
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


_GENERATORS = (np.random.Generator, np.random.RandomState, random.Random)
_CODE = (type, types.ModuleType, types.FunctionType, types.MethodType)
_NOT_FOLLOWED = (*_CODE, np.ndarray, str, bytes, int, float, complex, type(None))
"""Values the search does not look into: code, arrays and scalars hold no generator."""
_ITEMS = 64
"""Items of a list, tuple or dict looked at, at most (a board of cells is not searched whole)."""
_OBJECTS = 4096
"""Objects looked into, at most (the search stays well under the env host's call bound)."""


def _children(obj: Any) -> list[Any]:
    """The values ``obj`` holds: a container's items, an instance's ``__dict__`` values."""
    try:
        if isinstance(obj, dict):
            return list(obj.values())[:_ITEMS]
        if isinstance(obj, list | tuple | set | frozenset):
            return list(obj)[:_ITEMS]
        attributes = getattr(obj, "__dict__", None)
        return list(attributes.values()) if isinstance(attributes, dict) else []
    except Exception:  # an object that cannot be looked into holds nothing we can see
        return []


def _unused_base_generator(obj: Any) -> Any:
    """The generator ``gymnasium.Env.reset(seed=...)`` put on ``obj`` (``_np_random``) when the
    env never drew from it since: its state is a fresh one of its own seed (``_np_random_seed``).

    Every Gymnasium env that calls ``super().reset(seed=seed)``, as Gymnasium's docs say, holds
    one: on a deterministic env (CliffWalking, a grid world) it is no sign of randomness the
    seed should drive, so it is not counted. One the env drew from (FrozenLake's slippery
    moves, Taxi's start state) or seeded otherwise, and a generator of the env's own, are.
    ``None`` when ``obj`` holds no such generator (or gymnasium is not loaded: no env is one).
    """
    gymnasium = sys.modules.get("gymnasium")
    if gymnasium is None or not isinstance(obj, gymnasium.Env):
        return None
    try:
        attributes = vars(obj)
        generator, seed = attributes.get("_np_random"), attributes.get("_np_random_seed")
        if type(generator) is not np.random.Generator or type(seed) is not int or seed < 0:
            return None
        fresh = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
        same = fresh.bit_generator.state == generator.bit_generator.state
    except Exception:  # a generator whose state cannot be read: counted
        return None
    return generator if same else None


def holds_random_generator(env: Any, depth: int = 3) -> bool:
    """Whether ``env`` holds a ``numpy.random.Generator``, ``RandomState`` or ``random.Random``.

    The search starts at ``env.unwrapped`` (``env`` itself when it has none) and reads instance
    attributes (``vars``, so no property is called: a Gymnasium env's lazily built
    ``np_random`` is found as ``_np_random`` once set), following attributes that are plain
    instances (not classes, modules, functions, arrays or scalars) and the items of lists,
    tuples and dicts (each one level below its container), ``depth`` levels deep. PettingZoo
    envs keep their ``np_random`` on the env itself (pistonball), on an inner env (multiwalker)
    or on a wrapped library's env (the rlcard games). The generator that Gymnasium's own
    ``Env.reset(seed=...)`` puts on an env is not counted while the env never drew from it
    (:func:`_unused_base_generator`).

    Args:
        env: the env (or anything holding one).
        depth: how many levels of attributes to read.
    """
    try:
        root = env.unwrapped
    except Exception:  # no unwrapped (or a property that raises): the env itself
        root = env
    level: list[Any] = [root]
    seen: set[int] = set()
    for _ in range(depth):
        deeper: list[Any] = []
        for obj in level:
            if id(obj) in seen or len(seen) >= _OBJECTS:
                continue
            seen.add(id(obj))
            unused = _unused_base_generator(obj)
            for value in _children(obj):
                if isinstance(value, _GENERATORS) and value is not unused:
                    return True
                if not isinstance(value, _NOT_FOLLOWED):
                    deeper.append(value)
        level = deeper
    return False


def _searched(env: Any) -> bool:
    """The default ``holds_generator`` of :func:`check_determinism`: an adapter's raw env."""
    from marlspec.envs.base import AdapterBase

    return holds_random_generator(getattr(env, "raw", env) if isinstance(env, AdapterBase) else env)


def check_determinism(
    env_factory: Callable[[], Any],
    agent_factory: Callable[[], Any],
    *,
    seed: int = 0,
    episodes: int = 2,
    max_steps: int | None = None,
    holds_generator: Callable[[Any], bool] | None = None,
    unjudged: dict[str, str] | None = None,
) -> list[Finding]:
    """Run the env through the trainer six times and compare.

    Runs: a fresh instance A with ``seed``; a fresh instance B with ``seed`` (A vs B: DET-1);
    B again with ``seed`` (DET-2: re-seeding an instance that already ran reproduces); B with
    another seed, which should change something (DET-3, a SHOULD) when B holds a random
    generator: an env with nothing random in it (tic-tac-toe) gives the same episodes under
    every seed, and that is no finding; then B for one episode with seed 0, twice in a row
    (DET-2 again: seed 0 is the seed careless code takes for none, ``if seed:``, and two
    consecutive resets show a state kept over resets whatever its period, such as a first mover
    that alternates, which B's second run, ``episodes`` resets after its first, misses when
    the period divides ``episodes``). ``env_factory`` returns an env (or an adapter);
    ``agent_factory`` must return a fresh agent whose actions depend only on what it observes
    and its own seed, so the action script is the same when the env is.

    Args:
        env_factory: makes a fresh env instance.
        agent_factory: makes a fresh agent (one per run, in the order above).
        seed: the run seed of the runs with one seed.
        episodes: episodes per run (but the two runs with seed 0, of one episode each).
        max_steps: step limit per episode.
        holds_generator: asked of instance B, only when the two seeds gave identical episodes,
            whether it holds a random generator (DET-3 is reported only if it does). By default
            :func:`holds_random_generator` searches the env (an adapter's ``raw`` env).
        unjudged: filled with ``{"DET-3": why}`` when the run with the other seed raised (an
            agent replaying a fixed script may send actions the other seed's episodes refuse,
            such as a masked move): DET-3 is then not judged, DET-1 and DET-2 still are; and
            with ``{"DET-2": why}`` when a run with seed 0 raised: DET-2 was then judged for
            ``seed`` only, and is not passed (a finding of it still fails).

    Raises:
        Whatever a run with ``seed`` raises (a crashing env, a ``StepTimeout``): there is then
        nothing to compare; a ``StepTimeout`` of any run.
    """
    from marlspec.trainer.trainer import Trainer

    def record(env: Any, run_seed: int, count: int = episodes) -> Recording:
        recorder = EpisodeRecorder()
        trainer = Trainer(
            env,
            agent_factory(),
            [recorder],
            validation=None,
            max_steps=max_steps,
            recoverable=(),  # a step timeout raises: a run cut short is no run to compare
        )
        trainer.run(episodes=count, seed=run_seed)
        return recorder.recording

    def raised(err: BaseException) -> str:
        return getattr(err, "type_name", type(err).__name__)  # the env's, remotely

    first = env_factory()
    try:
        a = record(first, seed)
    finally:
        first.close()
    second = env_factory()
    zero: tuple[Recording, Recording] | None = None
    try:
        b = record(second, seed)
        c = record(second, seed)
        try:
            d: Recording | None = record(second, seed + 7919)
        except StepTimeout:  # a hang is a hang, whatever the actions
            raise
        except Exception as err:  # the env refused what the other seed's episodes were sent
            d = None
            if unjudged is not None:
                unjudged["DET-3"] = (
                    f"the run with seed {seed + 7919} raised {raised(err)} (the replayed "
                    "actions need not be valid under another seed)"
                )
        try:
            zero = (record(second, 0, 1), record(second, 0, 1))
        except StepTimeout:
            raise
        except Exception as err:
            if unjudged is not None:
                unjudged["DET-2"] = (
                    f"the same instance reset with seed 0 raised {raised(err)}; re-seeding "
                    f"was judged with seed {seed} only"
                )
        # the search for a generator last: it reads the env (marlspec's reading, not an env
        # call), and one that hangs there leaves the instance unusable for env runs
        seed_blind = (
            d is not None
            and first_difference(b, d) is None
            and (holds_generator or _searched)(second)
        )
    finally:
        second.close()
    found = compare_recordings(a, b, clause="DET-1", how=f"two fresh instances, seed {seed}")
    found += compare_recordings(
        b, c, clause="DET-2", how=f"the same instance reset again with seed {seed}"
    )
    if zero is not None and not any(f.clause == "DET-2" for f in found):
        found += [
            replace(f, message=f.message + _ZERO_HINT)
            for f in compare_recordings(
                *zero, clause="DET-2", how="the same instance reset with seed 0 twice in a row"
            )
        ]
    if seed_blind:
        found.append(
            Finding(
                "DET-3",
                f"seeds {seed} and {seed + 7919} gave identical episodes, yet the env holds "
                "a random generator: seed it from reset(seed=...) and draw the episode's "
                "randomness from it",
            )
        )
    return found


_ZERO_HINT = (
    " (reset(seed=0) must re-seed as any seed does: `if seed:` skips 0, test `seed is not "
    "None`; and nothing kept over resets, such as whose turn it is, may change an episode)"
)
