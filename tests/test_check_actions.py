"""The actions ``marlspec check`` generates are in their spaces, on spaces nobody tuned them for."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marlspec.conformance.actions import action_strategy

_TOP = int(np.iinfo(np.int64).max)
SPACES = [
    spaces.Discrete(5),
    spaces.Discrete(3, start=-2),
    spaces.Box(0, 255, shape=(3,), dtype=np.uint8),
    spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32),
    spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64),
    # int64 bounds near 2**63, which a float64 rounds past (up to 2**63: no int64 holds it)
    spaces.Box(low=_TOP - 1000, high=_TOP - 500, shape=(2,), dtype=np.int64),
    spaces.Box(low=-_TOP - 1, high=-_TOP + 500, shape=(1,), dtype=np.int64),
    spaces.MultiDiscrete([3, 4]),
    spaces.MultiDiscrete([3, 2**62], start=[-1, 2**62]),  # start + n is 2**63: past int64
    spaces.Discrete(2**62, start=2**62),
    spaces.MultiBinary(4),
]


@pytest.mark.parametrize("space", SPACES, ids=repr)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_every_generated_action_is_in_its_space(space: Any, data: st.DataObject) -> None:
    action = data.draw(action_strategy(space))
    assert space.contains(action), action
