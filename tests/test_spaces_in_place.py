"""A space edited in place (the same object, so every answer passes by identity) fails SP-2.

The space validator (fused or not) compares the env's spaces with copies of them as first seen
at every reset, at the step that ends an episode and every ``SNAPSHOT_EVERY``-th step; the env
host of ``marlspec check`` after every call (the corpus mutants ``NarrowsActionsInPlace`` and
``NarrowsBoundsInPlace`` prove that path through the CLI).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest
from corpus import ReferenceEnv
from gymnasium import spaces
from mutants import NarrowsActionsInPlace, NarrowsBoundsInPlace

import marlspec.trainer.trainer as trainer_module
from marlspec import RandomAgent, Trainer
from marlspec.checks.snapshot import SNAPSHOT_EVERY, SpaceSnapshot
from marlspec.checks.validators import default_validators
from marlspec.contracts import EnvSpec


def _run(env: Any, fused: bool, monkeypatch: pytest.MonkeyPatch, episodes: int = 2) -> Any:
    monkeypatch.setattr(
        trainer_module, "default_validators", functools.partial(default_validators, fused=fused)
    )
    with Trainer(env, RandomAgent(seed=0), validation="collect") as trainer:
        return trainer.run(episodes=episodes, seed=0, raise_on_failure=False)


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "validators"])
@pytest.mark.parametrize("mutant", [NarrowsActionsInPlace, NarrowsBoundsInPlace])
def test_a_space_edited_in_place_fails_sp2_at_the_end_of_the_episode(
    mutant: Any, fused: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a red team's envs narrowed action_space(a).n and observation_space(a).high in place and
    # were certified: SP-2 compared only answers that were other objects
    summary = _run(mutant, fused, monkeypatch)
    sp2 = [(f.episode, f.step, f.agent) for f in summary.findings if f.clause == "SP-2"]
    last = ReferenceEnv.max_cycles - 1
    agents = ReferenceEnv().possible_agents
    # each change once per episode (NarrowsActionsInPlace undoes it at reset, then redoes it)
    episodes = [0, 1] if mutant is NarrowsActionsInPlace else [0]
    assert sp2 == [(e, last, a) for e in episodes for a in agents]


class Long(ReferenceEnv):
    """The reference env with episodes of several comparison periods."""

    max_cycles = 3 * SNAPSHOT_EVERY
    leave_at = 2 * SNAPSHOT_EVERY

    def observe(self, agent: str) -> np.ndarray:
        obs = super().observe(agent)
        obs[0] %= 10  # the step count, inside the space's bounds
        return obs


class EditsThenRestores(Long):
    """Narrows agent_1's action space at step 3 and restores it a comparison period later:
    only a comparison inside the episode sees it."""

    def step(self, actions: dict[str, Any]) -> Any:
        if self.t in (3, SNAPSHOT_EVERY + 6):
            self.action_space("agent_1").n = 2 if self.t == 3 else 3
        return super().step({a: min(int(v), 1) for a, v in actions.items()})


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "validators"])
def test_an_edit_undone_before_the_episode_ends_is_seen_by_the_periodic_comparison(
    fused: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    summary = _run(EditsThenRestores, fused, monkeypatch, episodes=1)
    sp2 = [f for f in summary.findings if f.clause == "SP-2"]
    assert [(f.step, f.agent) for f in sp2] == [(SNAPSHOT_EVERY - 1, "agent_1")]
    assert f"every {SNAPSHOT_EVERY} steps" in sp2[0].message


def test_a_correct_env_has_no_finding_over_many_comparisons(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    summary = _run(Long, True, monkeypatch, episodes=3)
    assert summary.findings == ()


class Opaque(spaces.Space[Any]):
    """A space of the env's own without ``==`` (identity): a copy never equals it."""

    def contains(self, x: Any) -> bool:
        return True


class Locked(spaces.Discrete):
    """A space that cannot be deep-copied."""

    def __deepcopy__(self, memo: Any) -> Any:
        raise TypeError("cannot pickle '_thread.lock' object")


def test_a_space_that_cannot_be_copied_or_compared_is_not_watched() -> None:
    opaque, locked, box = Opaque(), Locked(3), spaces.Box(-1.0, 1.0, (2,), np.float32)
    spec = EnvSpec(("a", "b"), {"a": opaque, "b": box}, {"a": locked, "b": spaces.Discrete(2)})
    snapshot = SpaceSnapshot(spec)
    locked.n = np.int64(2)  # not watched: no copy to compare with
    assert snapshot.findings("at reset") == []
    box.high[1] = 0.5
    (finding,) = snapshot.findings("at reset")
    assert (finding.clause, finding.agent) == ("SP-2", "b")
    assert "0.5" in finding.message  # the bounds as they are now (a Box's repr keeps the old)


def test_a_change_is_reported_once_and_again_only_after_it_was_undone() -> None:
    space = spaces.Discrete(3)
    snapshot = SpaceSnapshot(EnvSpec(("a",), {"a": None}, {"a": space}))
    space.n = np.int64(2)
    assert len(snapshot.findings("x")) == 1
    assert snapshot.findings("x") == []  # the same change: reported already
    space.n = np.int64(3)
    assert snapshot.findings("x") == []  # as first seen again
    space.start = np.int64(1)
    assert len(snapshot.findings("x")) == 1


def test_an_exact_change_of_a_box_bound_is_seen_though_box_equality_is_allclose() -> None:
    space = spaces.Box(0.0, 1.0, (3,), np.float64)
    snapshot = SpaceSnapshot(EnvSpec(("a",), {"a": space}, {"a": spaces.Discrete(2)}))
    space.high[0] = 1.0 + 1e-9
    assert space == spaces.Box(0.0, 1.0, (3,), np.float64)  # gymnasium's == does not see it
    assert [f.clause for f in snapshot.findings("x")] == ["SP-2"]
