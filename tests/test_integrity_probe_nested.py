"""TC-7 for a ring of reused buffers inside dict and tuple observations.

The check's :class:`WindowedIntegrityProbe` compares the last ``depth`` outcomes whole at every
step and, past that window, remembers the arrays the env returned this episode: a ring of more
than ``depth`` buffers is found when a buffer is handed out again holding other values. It
remembered only observations that are plain arrays, so an env with a gymnasium ``Dict`` or
``Tuple`` observation space that rewrote a ring of ``depth + 2`` buffers in place passed TC-7.
The envs here are real PettingZoo parallel envs; one runs through ``check_env`` too.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv

from marlspec.checks import FindingLog, Mode
from marlspec.conformance import Profile, check_env
from marlspec.conformance.remote import CHECK_PROBE_DEPTH
from marlspec.contracts.frozen import freeze_mapping
from marlspec.envs.base import WindowedIntegrityProbe
from marlspec.envs.probe import SEEN_BYTES, SEEN_LEAVES, SEEN_PER_AGENT

RING = CHECK_PROBE_DEPTH + 2
"""Buffers per agent and field of the ring envs: more than the check's window compares."""


class NestedEnv(ParallelEnv):  # type: ignore[misc]
    """Two agents whose observation is ``{"image": uint8 (4, 4), "vector": float32 (3,)}``
    (``Dict``) or ``(image, vector)`` (``Tuple``), fresh arrays every step: correct. Episodes
    last ``max_cycles`` steps."""

    metadata = {"name": "nested_v0"}  # noqa: RUF012
    max_cycles = 3 * RING
    nested = "dict"

    def __init__(self) -> None:
        self.possible_agents = ["agent_0", "agent_1"]
        self.agents: list[str] = []
        self.t = 0
        self.calls = 0
        """Resets and steps of this instance, all episodes (what turns the rings)."""

    @functools.cache  # noqa: B019
    def observation_space(self, agent: str) -> spaces.Space[Any]:
        image = spaces.Box(0, 255, shape=(4, 4), dtype=np.uint8)
        vector = spaces.Box(-1e6, 1e6, shape=(3,), dtype=np.float32)
        if self.nested == "dict":
            return spaces.Dict({"image": image, "vector": vector})
        return spaces.Tuple((image, vector))

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return spaces.Discrete(3)

    def fields(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        """This step's image and vector of ``agent`` (fresh arrays)."""
        index = self.possible_agents.index(agent)
        image = np.full((4, 4), (self.t * 7 + index) % 256, dtype=np.uint8)
        vector = np.array([self.t, index, 0.5 * self.t], dtype=np.float32)
        return image, vector

    def observe(self, agent: str) -> Any:
        image, vector = self.fields(agent)
        return {"image": image, "vector": vector} if self.nested == "dict" else (image, vector)

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self.t = 0
        self.calls += 1
        self.agents = list(self.possible_agents)
        return {a: self.observe(a) for a in self.agents}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> Any:
        if not self.agents and self.t == 0:
            raise RuntimeError("step() before reset()")
        self.t += 1
        self.calls += 1
        obs = {a: self.observe(a) for a in self.agents}
        rewards = {a: float(actions[a]) for a in self.agents}
        terms = dict.fromkeys(self.agents, False)
        truncs = dict.fromkeys(self.agents, self.t >= self.max_cycles)
        infos: dict[str, dict[str, Any]] = {a: {} for a in self.agents}
        if self.t >= self.max_cycles:
            self.agents = []
        return obs, rewards, terms, truncs, infos


class RingDictEnv(NestedEnv):
    """The red team's env: each agent's image and vector come from a ring of ``RING``
    preallocated buffers, rewritten in place when their turn comes again (a fresh dict each
    step: only the arrays are reused). The ring turns on across episodes: the reset does not
    rewrite the buffer the last step returned (that the window would find)."""

    size = RING

    def __init__(self) -> None:
        super().__init__()
        self.rings = {
            a: [(np.zeros((4, 4), np.uint8), np.zeros(3, np.float32)) for _ in range(self.size)]
            for a in self.possible_agents
        }

    def fields(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        image, vector = self.rings[agent][self.calls % self.size]
        fresh_image, fresh_vector = super().fields(agent)
        image[:] = fresh_image
        vector[:] = fresh_vector
        return image, vector


class RingTupleEnv(RingDictEnv):
    nested = "tuple"


class RingImageOnlyEnv(NestedEnv):
    """Only the image comes from the ring; the vector is fresh each step."""

    def __init__(self) -> None:
        super().__init__()
        self.rings = {
            a: [np.zeros((4, 4), np.uint8) for _ in range(RING)] for a in self.possible_agents
        }

    def fields(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        image, vector = super().fields(agent)
        buffer = self.rings[agent][self.calls % RING]
        buffer[:] = image
        return buffer, vector


class ConstantRingEnv(NestedEnv):
    """Correct: a ring of ``RING`` precomputed images per agent (an animation's frames), handed
    out again and again but never written after they were made; and one static map shared by
    both agents' observations, also never written."""

    def __init__(self) -> None:
        super().__init__()
        self.frames = [np.full((4, 4), k, dtype=np.uint8) for k in range(RING)]
        self.static = np.arange(3, dtype=np.float32)

    def fields(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        return self.frames[self.t % RING], self.static


def _run(env: NestedEnv, episodes: int = 2) -> FindingLog:
    """``env`` through the check's probe the way its parallel adapter hands it outcomes."""
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, CHECK_PROBE_DEPTH)
    for episode in range(episodes):
        obs, _ = env.reset(seed=episode)
        probe.reset()
        probe.received(obs, freeze_mapping(obs))
        while env.agents:
            actions = {a: 1 for a in env.agents}
            probe.send(actions)
            obs = env.step(actions)[0]
            probe.received(obs, freeze_mapping(obs))
    probe.reset()
    return log


def _tc7(log: FindingLog) -> list[str]:
    return [f.message for f in log.findings if f.clause == "TC-7"]


@pytest.mark.parametrize("env", [RingDictEnv, RingTupleEnv])
def test_a_ring_of_nested_buffers_longer_than_the_window_fails_tc7(env: type[NestedEnv]) -> None:
    log = _run(env(), episodes=1)
    found = _tc7(log)
    assert found, "a ring of rewritten buffers inside the observations passed TC-7"
    assert {(f.clause, f.agent) for f in log.findings} == {("TC-7", "agent_0"), ("TC-7", "agent_1")}
    assert all(
        f"it returned {RING} calls earlier: it returned that very array again" in m for m in found
    ), found


@pytest.mark.parametrize("size", range(2, CHECK_PROBE_DEPTH + 1))
def test_a_nested_ring_within_the_window_is_found_by_the_window_alone(size: int) -> None:
    env = type(f"Ring{size}DictEnv", (RingDictEnv,), {"size": size})()
    found = [m for m in _tc7(_run(env, episodes=1)) if "'agent_0'" in m]
    # each outcome once, when its buffers were rewritten: as a whole, by the window
    assert len(found) == 3 * RING + 1 - size, found
    assert not any("that very array" in m or "the array at" in m for m in found), found


def test_the_finding_names_where_in_the_observation_the_buffer_is() -> None:
    found = _tc7(_run(RingImageOnlyEnv()))
    assert found
    assert all("obs['image']" in m for m in found), found
    assert not any("obs['vector']" in m for m in found)
    tuple_found = _tc7(_run(RingTupleEnv()))
    assert any("obs[0]" in m for m in tuple_found)
    assert any("obs[1]" in m for m in tuple_found)


def test_each_rewrite_is_one_finding_per_agent_and_field() -> None:
    # one episode of 3 * RING steps (and the reset's observations): each buffer after its first
    # hand-out is handed out again, rewritten, at every turn of the ring
    log = _run(RingImageOnlyEnv(), episodes=1)
    per_agent = [m for m in _tc7(log) if "'agent_0'" in m]
    assert len(per_agent) == 3 * RING + 1 - RING


class ClearsRingOnReset(NestedEnv):
    """Fresh dicts of fresh arrays each step, but it keeps every image it returned and zeroes
    them all in reset(): the early ones are past the window when the reset comes."""

    def __init__(self) -> None:
        super().__init__()
        self.returned: list[np.ndarray] = []

    def fields(self, agent: str) -> tuple[np.ndarray, np.ndarray]:
        image, vector = super().fields(agent)
        image += 1  # never all zeros
        self.returned.append(image)
        return image, vector

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        for image in self.returned:
            image.fill(0)
        self.returned = []
        return super().reset(seed, options)


def test_a_reset_that_rewrites_nested_arrays_returned_before_the_window_fails_tc7() -> None:
    found = _tc7(_run(ClearsRingOnReset(), episodes=2))
    assert any("in reset()" in m and "obs['image']" in m for m in found), found
    # every image agent_0 returned in the first episode, once: the window's four outcomes
    # compared whole, the older ones by their image
    assert len([m for m in found if "'agent_0'" in m]) == 3 * RING + 1, found


@pytest.mark.parametrize("nested", ["dict", "tuple"])
def test_fresh_nested_arrays_each_step_pass(nested: str) -> None:
    env = NestedEnv()
    env.nested = nested
    assert _run(env, episodes=3).findings == []


def test_a_ring_of_buffers_never_written_after_they_were_made_passes() -> None:
    # TC-7 forbids changing what was returned, not returning the same array again
    assert _run(ConstantRingEnv(), episodes=3).findings == []


def test_nested_arrays_are_remembered_within_the_caps() -> None:
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, CHECK_PROBE_DEPTH)
    probe.reset()
    kept = []  # a correct env that keeps every array it returned
    for t in range(SEEN_PER_AGENT * 3):
        obs = {"a": {"x": np.full(2, float(t)), "y": (np.zeros(1), np.ones(1))}}
        kept.append(obs)
        probe.received(obs, freeze_mapping(obs))
    # 64 observations of agent a, three arrays each
    assert len(probe._seen) == 3 * SEEN_PER_AGENT
    assert probe._seen_bytes <= SEEN_BYTES
    probe.reset()
    assert (probe._seen, probe._seen_bytes) == ({}, 0)
    assert log.findings == []


def test_a_deeply_nested_or_wide_observation_is_walked_only_so_far() -> None:
    log = FindingLog(Mode.COLLECT)
    probe = WindowedIntegrityProbe(log, CHECK_PROBE_DEPTH)
    probe.reset()
    deep: Any = np.zeros(1)
    for _ in range(100):
        deep = [deep]
    wide = {str(k): np.zeros(1) for k in range(10_000)}
    for _ in range(3):
        obs = {"deep": deep, "wide": wide}
        probe.received(obs, freeze_mapping(obs))
    # nothing of the list nested 100 deep, the first SEEN_LEAVES arrays of the wide dict
    assert len(probe._seen) == SEEN_LEAVES
    assert all(entry[3] == "wide" for entry in probe._seen.values())
    assert log.findings == []


CHECKED = Profile(examples=1, episodes=2, max_steps=3 * RING, drawn_steps=2, det_episodes=1)


def test_the_check_fails_a_ring_of_dict_buffers_with_tc7() -> None:
    report = check_env(RingDictEnv, profile=CHECKED, seed=0)
    assert report.verdict == "fail", report.findings
    assert {f.clause for f in report.violations} == {"TC-7"}, report.findings
    assert any("(the array at obs['image'])" in f.message for f in report.violations)


def test_the_check_passes_a_ring_of_constant_dict_buffers() -> None:
    report = check_env(ConstantRingEnv, profile=CHECKED, seed=0)
    assert report.verdict == "pass", report.findings
    assert report.findings == (), report.findings
