"""The reference envs force departures and one-legal-action masks, whatever the policy does.

An agent that answers for departed ids (TC-1) or mishandles a mask with one legal action (AG-1)
is caught only if the check shows it such steps: a policy that never reaches the goal must still
see agents terminate and be truncated mid-episode, and steps with exactly one legal action.
"""

from __future__ import annotations

import numpy as np
import pytest

from marlspec.envs.references import FORCED_EVERY, REFERENCE_ENVS

DEPARTURES = {
    "masked_grid": {"terminated", "truncated"},
    "box_control": {"truncated"},
    "dict_multi": {"terminated"},
}


def _mask(observation, info):
    if isinstance(observation, dict) and "action_mask" in observation:
        return np.asarray(observation["action_mask"])
    return None if "action_mask" not in info else np.asarray(info["action_mask"])


def _still(space, mask):
    """The laziest legal action: the first allowed one (never moves towards a goal by choice)."""
    if mask is not None and hasattr(space, "n"):
        return int(np.flatnonzero(mask)[0])
    return np.zeros(space.shape, dtype=space.dtype)


@pytest.mark.parametrize("name", sorted(REFERENCE_ENVS))
@pytest.mark.parametrize("seed", [0, 1, 7])
def test_agents_leave_mid_episode_on_a_schedule_whatever_the_policy(name, seed):
    env = REFERENCE_ENVS[name]()
    obs, infos = env.reset(seed=seed)
    mid_episode: set[str] = set()
    single_legal_steps = 0
    t = 0
    while env.agents:
        masks = {a: _mask(obs[a], infos[a]) for a in env.agents}
        if any(m is not None and int(m.sum()) == 1 for m in masks.values()):
            single_legal_steps += 1
            assert t % FORCED_EVERY == 2
        actions = {a: _still(env.action_space(a), masks[a]) for a in env.agents}
        obs, _, term, trunc, infos = env.step(actions)
        t += 1
        assert set(obs) == set(actions)  # an outcome for every id that acted, none other
        if env.agents:  # somebody stays: whoever left, left mid-episode
            mid_episode |= {"terminated" for a in term if term[a]}
            mid_episode |= {"truncated" for a in trunc if trunc[a]}
        assert not set(env.agents) - set(actions)  # nobody comes back
    assert mid_episode >= DEPARTURES[name]
    if name != "box_control":  # the masked envs
        assert single_legal_steps >= 2


def test_the_single_legal_move_of_the_grid_is_never_the_no_op():
    env = REFERENCE_ENVS["masked_grid"]()
    for seed in range(5):
        _, infos = env.reset(seed=seed)
        for t in range(1, 20):
            if not env.agents:
                break
            actions = {a: int(np.flatnonzero(infos[a]["action_mask"])[0]) for a in env.agents}
            _, _, _, _, infos = env.step(actions)
            for a in env.agents:
                mask = infos[a]["action_mask"]
                if t % FORCED_EVERY == 2:
                    assert int(mask.sum()) == 1
                    assert mask[0] == 0
