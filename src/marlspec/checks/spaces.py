"""Spaces, dtypes, shapes and state (SP clauses)."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.frozen import ReadOnlyDict
from marlspec.contracts.needs import Needs
from marlspec.contracts.records import ResetData, StepData
from marlspec.trainer.hooks import Callback

from .findings import Finding, FindingLog, brief
from .snapshot import SNAPSHOT_EVERY, first_seen

__all__ = [
    "SpaceValidator",
    "describe_mismatch",
    "in_place_due",
    "membership",
    "space_answers",
    "stability_findings",
]


class _SpaceSource(Protocol):
    def observation_space(self, agent: str) -> Any: ...
    def action_space(self, agent: str) -> Any: ...


def space_answers(env: _SpaceSource, agents: tuple[str, ...]) -> list[tuple[Any, Any]]:
    """Each agent's ``(observation_space, action_space)`` as ``env`` answers now, asked agent
    by agent, observation first (the SP-2 queries of one step). A source that forwards to
    another (the trainer's view of the env it holds now) may answer them all at once, with a
    ``space_answers(agents)`` method that asks the same in the same order."""
    own = getattr(env, "space_answers", None)
    if own is not None:
        answers: list[tuple[Any, Any]] = own(agents)
        return answers
    return [(env.observation_space(agent), env.action_space(agent)) for agent in agents]


def stability_findings(
    spec: EnvSpec,
    env: _SpaceSource,
    agents: tuple[str, ...],
    current: EnvSpec | None = None,
    answers: list[tuple[Any, Any]] | None = None,
    *,
    in_place: bool = True,
) -> list[Finding]:
    """SP-2 when an agent's space now differs from the one in ``spec``; SP-5 (a SHOULD) when it
    is an equal but new object compared with ``current`` (the spec of the env instance asked,
    which differs from ``spec`` after the env was rebuilt; default ``spec``). ``answers``: what
    :func:`space_answers` got from ``env`` this step (asked here when not given).

    An answer that is the object first seen passes by identity; ``in_place``: also SP-2 for such
    an object edited since (``current``'s spaces compared with their copies as first seen,
    :func:`~marlspec.checks.snapshot.first_seen`), at every call (the env host of ``marlspec
    check`` calls this after every reset and step). The space validator makes that comparison
    at chosen steps (:meth:`SpaceValidator.in_place_findings`) and passes ``False``."""
    found = []
    same = current or spec
    if answers is None:
        answers = space_answers(env, agents)
    for agent, answer in zip(agents, answers, strict=True):
        for kind, now, first, mine in (
            ("observation", answer[0], spec.observation_spaces, same.observation_spaces),
            ("action", answer[1], spec.action_spaces, same.action_spaces),
        ):
            if now is mine.get(agent):
                continue
            was = first.get(agent)
            if now == was:
                found.append(
                    Finding(
                        "SP-5",
                        f"{kind}_space({agent!r}) returned a new object "
                        "equal to the first; return the same object (cache it)",
                        agent=agent,
                    )
                )
            else:
                found.append(
                    Finding(
                        "SP-2",
                        f"{kind}_space({agent!r}) changed from {was} to "
                        f"{now}; spaces must not change",
                        agent=agent,
                    )
                )
    if in_place:
        found += first_seen(same).findings("after this call")
    return found


def describe_mismatch(space: Any, value: Any) -> str:
    """Why ``value`` is not in ``space``, in terms of dtype, shape or bounds where possible."""
    dtype = getattr(space, "dtype", None)
    shape = getattr(space, "shape", None)
    if isinstance(value, np.ndarray) and dtype is not None and shape is not None:
        if value.dtype != dtype:
            return f"dtype {value.dtype} where the space has {dtype}"
        if tuple(value.shape) != tuple(shape):
            return f"shape {value.shape} where the space has {tuple(shape)}"
        return f"a value outside the space's bounds ({brief(space, 200)})"
    return f"{type(value).__name__} {brief(value)}, not in {brief(space, 200)}"


_SMALL = 64
"""Arrays up to this size are bounds-checked element by element in Python (faster than numpy's
per-call overhead); larger ones with numpy."""


def _uniform_bounds(space: Any) -> tuple[float, float] | None:
    """The Box's one low and one high, as the exact Python numbers of its dtype (``item()``:
    an int64 bound stays an int; ``float()`` rounded one near 2**63 past values it bounds)."""
    low, high = np.asarray(space.low), np.asarray(space.high)
    if low.size and (low == low.flat[0]).all() and (high == high.flat[0]).all():
        return low.flat[0].item(), high.flat[0].item()
    return None


def _full_range(low: Any, high: Any, dtype: Any) -> bool:
    """Whether every value of the integer ``dtype`` is inside the bounds, element by element
    (compared as exact ints: a float would round an int64 bound)."""
    if np.dtype(dtype).kind not in "iu":
        return False
    info = np.iinfo(dtype)
    try:
        return int(np.max(low)) <= info.min and int(np.min(high)) >= info.max
    except (TypeError, ValueError, OverflowError):  # empty or non-finite bounds: compare
        return False


_MEMBERS: dict[int, tuple[Any, Callable[[Any], bool]]] = {}


def membership(space: Any) -> Callable[[Any], bool]:
    """The test ``value in space`` (``space.contains``), compiled once per space object.

    ``Box``, ``Discrete`` and ``Dict`` (of any spaces) get exact fast paths (same answers as
    gymnasium's ``contains``, which costs several times more); a Box's dtype, shape and bounds
    are read when it is first tested (spaces do not change: SP-2), a Discrete's ``start`` and
    ``n`` when it is compiled, as Python ints, with the numpy integer types that cast safely to
    its ``dtype``, and used while its attributes are still those objects; a Dict's subspaces
    while ``space.spaces`` is the mapping it had. Every other space, and every value the fast
    paths do not cover, is asked ``space.contains``; a space that raises there does not contain
    the value.
    """
    cached = _MEMBERS.get(id(space))
    if cached is None or cached[0] is not space:
        if len(_MEMBERS) > 4096:
            _MEMBERS.clear()
        cached = _MEMBERS[id(space)] = (space, _compile(space))
    return cached[1]


_NUMPY_INTS = (np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64)


def _asked(space: Any, value: Any) -> bool:
    try:
        return bool(space.contains(value))
    except Exception:  # a space that cannot even look at the value: not contained
        return False


def _compile(space: Any) -> Callable[[Any], bool]:
    kind = type(space)
    if kind is spaces.Discrete:
        start, n, dtype = space.start, space.n, getattr(space, "dtype", None)
        # Python ints, added as ints (numpy's int64 start + n wraps past 2**63)
        low, end = int(start), int(start) + int(n)
        # numpy integer scalars (what RandomAgent and most numpy agents act with) are in the
        # space when their value is in range and their dtype casts safely to the space's
        castable = frozenset(t for t in _NUMPY_INTS if dtype is not None and np.can_cast(t, dtype))

        def discrete(value: Any) -> bool:
            if type(value) is int:
                if space.start is start and space.n is n:  # as compiled (not reassigned)
                    return low <= value < end
                return int(space.start) <= value < int(space.start) + int(space.n)
            if (
                type(value) in castable
                and space.start is start
                and space.n is n
                and getattr(space, "dtype", None) is dtype
            ):
                return low <= int(value) < end
            return _asked(space, value)

        return discrete
    if kind is spaces.Dict:
        return _compile_dict(space)
    if kind is not spaces.Box:
        return functools.partial(_asked, space)
    dtype, shape, low, high = space.dtype, space.shape, space.low, space.high
    bounds = _uniform_bounds(space)
    size = math.prod(shape)
    # uniform bounds and few real elements: compared in Python (faster than numpy's per-call
    # cost); tolist() gives each element exactly (a float32 as the float it is)
    python = bounds is not None and 0 < size <= _SMALL and dtype.kind in "biuf"
    lo, hi = bounds if python and bounds is not None else (0.0, 0.0)
    full = _full_range(low, high, dtype)  # a uint8 image in 0..255: dtype and shape decide
    if python and not full:
        return _small_box(space, shape, dtype, lo, hi)

    def box(value: Any) -> bool:
        if type(value) is not np.ndarray or value.shape != shape:
            return _asked(space, value)
        kind = value.dtype
        if kind is not dtype and kind != dtype:
            return _asked(space, value)
        if full:
            return True
        return bool(((value >= low) & (value <= high)).all())

    return box


def _small_box(
    space: Any, shape: tuple[int, ...], dtype: Any, lo: float, hi: float
) -> Callable[[Any], bool]:
    """The Box test of :func:`_compile` for few elements with uniform bounds (the common
    observation), compared in Python with nothing but the shape left to decide at call time."""
    ndarray = np.ndarray
    flat = len(shape) == 1

    def small_box(value: Any) -> bool:
        if type(value) is not ndarray or value.shape != shape:
            return _asked(space, value)
        kind = value.dtype
        if kind is not dtype and kind != dtype:
            return _asked(space, value)
        for item in value.tolist() if flat else value.ravel().tolist():
            if not lo <= item <= hi:  # outside, or NaN (no comparison holds)
                return False
        return True

    return small_box


def _compile_dict(space: Any) -> Callable[[Any], bool]:
    """A Dict's test: the keys, then each value by its subspace's compiled test (what
    ``Dict.contains`` does with each subspace's ``contains``), while ``space.spaces`` is still
    the mapping it was compiled from; a value that is not a plain dict is asked of the space."""
    subspaces = space.spaces
    tests = tuple((key, membership(subspace)) for key, subspace in subspaces.items())

    def dict_space(value: Any) -> bool:
        if (
            (type(value) is not dict and type(value) is not ReadOnlyDict)
            or space.spaces is not subspaces
            or len(subspaces) != len(tests)
        ):
            return _asked(space, value)
        try:
            if value.keys() != subspaces.keys():
                return False
            for key, test in tests:
                if not test(value[key]):
                    return False
        except Exception:  # keys edited in place since, or a key whose hash or == raises
            return _asked(space, value)
        return True

    return dict_space


def _contains(space: Any, value: Any) -> bool:
    """``space.contains(value)``, through the space's compiled :func:`membership` test."""
    return membership(space)(value)


def in_place_due(data: StepData) -> bool:
    """Whether the step is one at which the space validator compares the env's spaces with
    their copies as first seen (:meth:`SpaceValidator.in_place_findings`): it ends the episode,
    or it is an episode's ``SNAPSHOT_EVERY``-th, ``2 * SNAPSHOT_EVERY``-th... step."""
    return not data.next_agents or data.step % SNAPSHOT_EVERY == SNAPSHOT_EVERY - 1


class SpaceValidator(Callback):
    """Checks observations (SP-1), space stability (SP-2), state (SP-3) and actions (SP-4).

    Args:
        log: where findings go.
        spec: the spaces read when the env was adapted; later answers must equal them.
        env: asked for its spaces again at every reset and step (SP-2); its spaces are also
            compared with copies of them as first seen, for a space edited in place, at every
            reset, at the step that ends an episode and every ``SNAPSHOT_EVERY``-th step.
    """

    reads = Needs.OBSERVATIONS | Needs.STATE  # SP-1 observations, SP-3 state

    def __init__(self, log: FindingLog, spec: EnvSpec, env: _SpaceSource) -> None:
        self.log = log
        self.spec = spec
        self.env = env
        self._state_shape: tuple[tuple[int, ...], Any] | None = None

    def current(self) -> EnvSpec | None:
        """The spec of the env instance asked now (after a rebuild, not ``spec``), if known."""
        current = getattr(self.env, "spec", None)
        return current if isinstance(current, EnvSpec) else None

    def _stable(
        self, agents: tuple[str, ...], answers: list[tuple[Any, Any]] | None = None
    ) -> list[Finding]:
        return stability_findings(
            self.spec, self.env, agents, self.current(), answers, in_place=False
        )

    def in_place_findings(self, data: StepData | None) -> list[Finding]:
        """SP-2 for a space of the env instance asked now that was edited in place, when the
        comparison is due: at a reset (``data`` is ``None``), at the step that ends the episode
        (no ``next_agents``) and at every ``SNAPSHOT_EVERY``-th step of an episode (the steps
        ``SNAPSHOT_EVERY - 1``, ``2 * SNAPSHOT_EVERY - 1``...: :func:`in_place_due`); else
        nothing."""
        if data is None:
            when = "at reset"
        elif not data.next_agents:
            when = "at the end of the episode"
        elif in_place_due(data):
            when = f"at its comparison every {SNAPSHOT_EVERY} steps"
        else:
            return []
        return first_seen(self.current() or self.spec).findings(when)

    def observation_findings(self, observations: Mapping[str, Any]) -> list[Finding]:
        """SP-1 for every observation of ``observations`` not in its agent's space (a possible
        agent whose ``observation_space`` is ``None`` has no space to be in)."""
        found = []
        spaces = self.spec.observation_spaces
        for agent, obs in observations.items():
            space = spaces.get(agent)
            if space is None and agent in spaces:
                found.append(
                    Finding(
                        "SP-1",
                        f"observation of {agent!r} has no space to be in: "
                        f"observation_space({agent!r}) returned None",
                        agent=agent,
                    )
                )
            elif space is not None and not _contains(space, obs):
                found.append(
                    Finding(
                        "SP-1",
                        f"observation of {agent!r} is {describe_mismatch(space, obs)}",
                        agent=agent,
                    )
                )
        return found

    def state_findings(self, state: np.ndarray | None) -> list[Finding]:
        """SP-3 for one state (the first state's shape and dtype are the reference)."""
        if state is None:
            return []
        key = (tuple(state.shape), state.dtype)
        if self._state_shape is None:
            self._state_shape = key
        elif key != self._state_shape:
            return [
                Finding(
                    "SP-3",
                    f"state() changed from shape {self._state_shape[0]} dtype "
                    f"{self._state_shape[1]} to shape {key[0]} dtype {key[1]}",
                )
            ]
        space = self.spec.state_space
        if space is not None and not _contains(space, state):
            return [Finding("SP-3", f"state() is {describe_mismatch(space, state)}")]
        return []

    def on_reset(self, data: ResetData) -> None:
        found = self._stable(data.agents) + self.in_place_findings(None)
        found += self.observation_findings(data.observations)
        found += self.state_findings(data.state)
        if found:
            self.log.report(replace(f, episode=data.episode) for f in found)

    def after_step(self, data: StepData) -> None:
        self.check_step(data)

    def check_step(self, data: StepData, answers: list[tuple[Any, Any]] | None = None) -> None:
        """What ``after_step`` checks, with the step's SP-2 ``answers`` when already asked."""
        found = self._stable(data.agents, answers) + self.in_place_findings(data)
        for agent, action in data.actions.items():
            space = self.spec.action_spaces.get(agent)
            if space is not None and not _contains(space, action):
                found.append(
                    Finding(
                        "SP-4",
                        f"the agent's action for {agent!r} is {describe_mismatch(space, action)}",
                        agent=agent,
                    )
                )
        found += self.observation_findings(data.next_observations)
        found += self.state_findings(data.next_state)
        if found:
            self.log.report(replace(f, episode=data.episode, step=data.step) for f in found)
