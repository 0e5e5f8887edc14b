"""The project's agents. ``make_good_agent`` conforms; ``make_bad_agent`` carries a planted bug.

Both are agent factories in marlspec's sense: called with the env's ``EnvSpec``, they return
an object with ``get_action(request)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from marlspec import ActionRequest, EnvSpec

STAY, LEFT, RIGHT = 0, 1, 2


class Forager:
    """Walks straight to the food. It has no randomness, so it declares itself deterministic."""

    deterministic = True

    def __init__(self, spec: EnvSpec) -> None:
        self.ids = spec.possible_agents

    def direction(self, observation: Any) -> int:
        x, food = float(observation[0]), float(observation[1])
        return RIGHT if food > x else LEFT if food < x else STAY

    def get_action(self, request: ActionRequest) -> dict[str, int]:
        actions = {}
        for agent in request.agents:
            move = self.direction(request.observations[agent])
            mask = request.infos[agent].get("action_mask")
            actions[agent] = move if mask is None or mask[move] else STAY
        return actions


class BlindForager(Forager):
    """The planted bug: it explores with random steps left and right and never looks at the
    ``action_mask``, so at either end of the track it steps off (marlspec reports AG-1)."""

    def __init__(self, spec: EnvSpec) -> None:
        super().__init__(spec)
        self.rng = np.random.default_rng(0)

    def get_action(self, request: ActionRequest) -> dict[str, int]:
        return {agent: LEFT if int(self.rng.integers(2)) else RIGHT for agent in request.agents}


def make_good_agent(spec: EnvSpec) -> Forager:
    """The agent the project ships."""
    return Forager(spec)


def make_bad_agent(spec: EnvSpec) -> BlindForager:
    """The agent with the planted bug (its test fails on purpose)."""
    return BlindForager(spec)
