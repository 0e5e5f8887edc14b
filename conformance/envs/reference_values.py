"""Correct envs whose values are unusual but valid, for the checker's own tests: each must pass.

``MaskedMultiDiscreteEnv`` masks its ``MultiDiscrete`` actions with gymnasium's tuple of one mask
per sub-action and refuses a masked move, as masked games do; ``NumpyInfosEnv`` puts numpy's own
values in its infos (a masked array, a polynomial, a ufunc, its own seeded ``Generator``: equal
across the determinism runs by its state, not its identity).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from reference import ReferenceEnv


class MaskedMultiDiscreteEnv(ReferenceEnv):
    MASK = (np.array([1, 1, 0], np.int8), np.array([0, 1, 1], np.int8))

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.MultiDiscrete:
        return spaces.MultiDiscrete([3, 3])

    def masked(self, infos: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        return {a: {**info, "action_mask": self.MASK} for a, info in infos.items()}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, infos = super().reset(seed, options)
        return obs, self.masked(infos)

    def step(self, actions: dict[str, Any]):
        for agent, action in actions.items():
            if not all(m[int(v)] for m, v in zip(self.MASK, action, strict=True)):
                raise ValueError(f"illegal move {action} for {agent}")
        obs, rewards, terms, truncs, infos = super().step(
            {a: int(np.sum(v)) % 3 for a, v in actions.items()}
        )
        return obs, rewards, terms, truncs, self.masked(infos)


class NumpyInfosEnv(ReferenceEnv):
    def extra(self) -> dict[str, Any]:
        return {
            "scan": np.ma.masked_array([1.0, 2.0, float(self.t)], mask=[False, True, False]),
            "fit": np.polynomial.Polynomial([1.0, float(self.t)]),
            "combine": np.add,
            "noise": self.rng,  # its own seeded generator, as it stands after the step
        }

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, infos = super().reset(seed, options)
        return obs, {a: self.extra() for a in infos}

    def step(self, actions: dict[str, Any]):
        obs, rewards, terms, truncs, infos = super().step(actions)
        return obs, rewards, terms, truncs, {a: self.extra() for a in infos}
