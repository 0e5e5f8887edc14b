"""Observations nobody else can reach are marked read-only in place, not copied; the rest are
copied (``contracts.frozen.take_mapping``, used by the parallel adapter). With validation on,
the probe compares each copied one with the env's original at the next step (TC-7); a taken one
the env cannot reach, so it is not compared.

Each env below returns its observations in one of the ways real envs do; the records must hold
what the env returned at that step, read-only, whatever the env does with its objects later, and
the env must keep working (an array it still holds is never made read-only under it).
"""

from __future__ import annotations

import subprocess
import sys
import weakref
from typing import Any, ClassVar

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

from marlspec import Callback, Needs, StepData, Trainer
from marlspec.contracts.frozen import freeze_mapping, take_mapping

AGENTS = ["a", "b"]
STEPS = 6
_OBSERVATION_SPACE = spaces.Box(-1.0, 100.0, shape=(2,), dtype=np.float32)
_ACTION_SPACE = spaces.Discrete(2)


class Shaped(ParallelEnv):  # type: ignore[misc]
    """A two-agent env whose step observation at step t is ``[t, t]``, returned as ``how`` says.

    ``fresh``: new arrays each step (what most envs do); ``keeps_dict``: the same dict object
    every step, refilled; ``keeps_arrays``: fresh arrays that the env also stores; ``reuses``:
    one buffer per agent written in place (the TC-7 bug); ``views``: rows of one matrix;
    ``keeps_tuple``: the env stores the whole step result; ``memoryview``: the env keeps a
    memoryview of each array; ``weakref``: a weak reference to each; ``foreign``: arrays over a
    bytearray (they do not own their memory); ``shared``: one array for both agents.
    """

    metadata: ClassVar[dict[str, str]] = {"name": "shaped"}

    def __init__(self, how: str) -> None:
        self.how = how
        self.possible_agents = list(AGENTS)
        self.agents: list[str] = []
        self.t = 0
        self.kept: Any = None
        self.buffers = {a: np.zeros(2, dtype=np.float32) for a in AGENTS}
        self.matrix = np.zeros((2, 2), dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Box:
        return _OBSERVATION_SPACE

    def action_space(self, agent: str) -> spaces.Discrete:
        return _ACTION_SPACE

    def _observations(self) -> dict[str, np.ndarray]:
        t = float(self.t)
        how = self.how
        if how in ("fresh", "keeps_arrays", "keeps_tuple", "memoryview", "weakref"):
            self._scribble()  # into what it returned a step ago, through what it kept
            obs = {a: np.full(2, t, dtype=np.float32) for a in self.agents}
            if how == "keeps_arrays":
                self.kept = list(obs.values())
            elif how == "memoryview":
                self.kept = [memoryview(v) for v in obs.values()]
            elif how == "weakref":
                self.kept = [weakref.ref(v) for v in obs.values()]
            return obs
        if how == "keeps_dict":
            if self.kept is None:
                self.kept = {}
            for a in self.agents:
                self.kept[a] = self.buffers[a]
                self.buffers[a][:] = t
            return self.kept  # type: ignore[no-any-return]
        if how == "reuses":
            for a in self.agents:
                self.buffers[a][:] = t
            return {a: self.buffers[a] for a in self.agents}
        if how == "views":
            self.matrix[:] = t
            return {a: self.matrix[i] for i, a in enumerate(self.agents)}
        if how == "foreign":  # the env keeps the memory and writes into it a step later
            self._scribble()
            self.kept = [bytearray(np.full(2, t, dtype=np.float32).tobytes()) for _ in self.agents]
            return {
                a: np.frombuffer(m, np.float32) for a, m in zip(self.agents, self.kept, strict=True)
            }
        assert how == "shared"
        one = np.full(2, t, dtype=np.float32)
        return dict.fromkeys(self.agents, one)

    def _scribble(self) -> None:
        if self.kept is None:
            return
        if self.how == "foreign":
            for memory in self.kept:
                memory[:] = np.full(2, -1.0, dtype=np.float32).tobytes()
        if self.how == "keeps_arrays":
            for array in self.kept:
                array[:] = -1.0
        elif self.how == "keeps_tuple":
            for array in self.kept[0].values():
                array[:] = -1.0
        elif self.how == "memoryview":
            for view in self.kept:
                view[0] = -1.0
        elif self.how == "weakref":
            for ref in self.kept:
                array = ref()
                if array is not None:  # alive while a record holds it
                    array[:] = -1.0

    def reset(self, seed: int | None = None, options: Any = None) -> Any:
        self.agents = list(AGENTS)
        self.t = 0
        self.kept = None
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> Any:
        self.t += 1
        obs = self._observations()
        done = self.t >= STEPS
        result = (
            obs,
            {a: 1.0 for a in self.agents},
            {a: False for a in self.agents},
            {a: done for a in self.agents},
            {a: {} for a in self.agents},
        )
        if self.how == "keeps_tuple":
            self.kept = result
        if done:
            self.agents = []
        return result


REWRITERS = [
    "keeps_dict",
    "keeps_arrays",
    "reuses",
    "views",
    "keeps_tuple",
    "memoryview",
    "weakref",
    "foreign",
]
"""The ``Shaped`` envs that can still reach what they returned, and write into it a step later."""


class Keep(Callback):
    reads = Needs.OBSERVATIONS

    def __init__(self) -> None:
        self.steps: list[StepData] = []

    def after_step(self, data: StepData) -> None:
        self.steps.append(data)


class Zero:
    reads = Needs.OBSERVATIONS

    def get_action(self, request: Any) -> dict[str, int]:
        return dict.fromkeys(request.agents, 0)


def _run(how: str) -> tuple[Shaped, list[StepData]]:
    env = Shaped(how)
    keep = Keep()
    summary = Trainer(env, Zero(), callbacks=[keep], validation=None).run(episodes=1, seed=0)
    assert not summary.exceptions
    assert summary.steps == STEPS
    return env, keep.steps


def _assert_history(steps: list[StepData]) -> None:
    """Each record holds what the env returned at its step, read-only."""
    for t, data in enumerate(steps, start=1):
        for agent in AGENTS:
            value = data.next_observations[agent]
            assert not value.flags.writeable
            assert value.tolist() == [float(t), float(t)], (t, agent, value)


def _spied(
    how: str, hold: bool, validation: str | None = None
) -> tuple[list[dict[str, int]], list[StepData], list[Any]]:
    """Run a ``how`` env whose step is wrapped: the ids of the arrays each step returned, the
    records, and (``hold``) the arrays themselves, kept by the wrapper."""
    env = Shaped(how)
    keep = Keep()
    ids: list[dict[str, int]] = []
    held: list[Any] = []
    step = env.step

    def spy(actions: dict[str, int]) -> Any:
        result = step(actions)
        ids.append({a: id(v) for a, v in result[0].items()})
        if hold:
            held.extend(result[0].values())
        return result

    env.step = spy  # type: ignore[method-assign]
    summary = Trainer(env, Zero(), callbacks=[keep], validation=validation).run(episodes=1, seed=0)
    assert summary.findings == ()
    return ids, keep.steps, held


@pytest.mark.parametrize("validation", [None, "strict"])
def test_fresh_arrays_are_taken_read_only_not_copied(validation: str | None) -> None:
    ids, steps, _ = _spied("fresh", hold=False, validation=validation)
    _assert_history(steps)
    assert [{a: id(v) for a, v in d.next_observations.items()} for d in steps] == ids
    # the same env, but something else holds the arrays: they are copied, left writable
    ids, steps, held = _spied("fresh", hold=True, validation=validation)
    _assert_history(steps)
    assert all(
        id(d.next_observations[a]) != step_ids[a]
        for d, step_ids in zip(steps, ids, strict=True)
        for a in AGENTS
    )
    assert all(v.flags.writeable for v in held)


@pytest.mark.parametrize("how", [*REWRITERS, "shared"])
def test_what_the_env_can_still_reach_is_copied_and_the_env_keeps_working(how: str) -> None:
    env, steps = _run(how)
    _assert_history(steps)
    # the env's own objects stay writable: it can go on writing into them
    if how in ("keeps_dict", "reuses"):
        assert all(b.flags.writeable for b in env.buffers.values())
        assert not any(
            np.shares_memory(d.next_observations[a], env.buffers[a]) for d in steps for a in AGENTS
        )
    if how == "views":
        assert env.matrix.flags.writeable
    if how == "keeps_arrays":
        assert all(v.flags.writeable for v in env.kept)
    if how == "keeps_tuple":
        assert all(v.flags.writeable for v in env.kept[0].values())
    if how == "memoryview":
        assert all(not m.readonly for m in env.kept)
    if how == "weakref":
        assert all(ref() is None or ref().flags.writeable for ref in env.kept)


def test_take_mapping_takes_only_a_dict_held_once_whose_arrays_it_alone_holds() -> None:
    fresh = {"a": np.arange(3.0), "b": np.arange(3.0)}
    ids = {k: id(v) for k, v in fresh.items()}
    taken = take_mapping(fresh)
    assert {k: id(v) for k, v in taken.items()} == ids
    assert not any(v.flags.writeable for v in taken.values())

    held = np.arange(3.0)
    mixed = {"a": np.arange(3.0), "b": held}
    copied = take_mapping(mixed)
    assert copied["b"] is not held
    assert held.flags.writeable
    assert not copied["b"].flags.writeable
    assert copied["b"].tolist() == held.tolist()

    twice = {"a": np.arange(3.0)}
    alias = twice  # a second holder of the dict: its values could be reached through it
    out = take_mapping(twice)
    assert out["a"] is not alias["a"]
    assert alias["a"].flags.writeable

    other = {"a": [1.0, 2.0], "b": {}}  # not arrays: frozen as freeze_mapping freezes them
    assert take_mapping(other) == freeze_mapping(other)


@pytest.mark.parametrize("how", REWRITERS)
def test_with_validation_every_observation_the_env_rewrites_later_is_tc7(how: str) -> None:
    """Each of these envs writes, one step later, into what it returned (through a reference,
    a view, a buffer or memory it kept): those are copied, and the probe sees the change."""
    keep = Keep()
    summary = Trainer(Shaped(how), Zero(), callbacks=[keep], validation="collect").run(
        episodes=1, seed=0
    )
    assert "TC-7" in {f.clause for f in summary.findings}
    _assert_history(keep.steps)  # the records hold what was returned, whatever the env did


def test_with_validation_an_env_that_rewrites_nothing_is_clean() -> None:
    for how in ("fresh", "shared"):
        summary = Trainer(Shaped(how), Zero(), validation="collect").run(episodes=1, seed=0)
        assert [f for f in summary.findings if f.clause.startswith("TC")] == [], how


def test_an_interpreter_without_reference_counts_copies_everything() -> None:
    code = (
        "import sys; del sys.getrefcount\n"
        "import numpy as np\n"
        "from marlspec.contracts import frozen\n"
        "fresh = {'a': np.zeros(2)}\n"
        "ident = id(fresh['a'])\n"
        "out = frozen.take_mapping(fresh)\n"
        "assert frozen._SOLE == -1, frozen._SOLE\n"
        "assert id(out['a']) != ident and fresh['a'].flags.writeable\n"
        "print('copied')\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "copied"
