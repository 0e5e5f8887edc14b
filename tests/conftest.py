"""Shared test set-up: Hypothesis profiles (``ci`` is loaded when HYPOTHESIS_PROFILE=ci or CI),
and the ``domain`` fixture of the ROS tests."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, max_examples=50)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))


@pytest.fixture
def domain() -> Iterator[int]:
    """A leased ROS domain id of this test's own (``ROS_DOMAIN_ID`` set for its duration)."""
    from marlspec.ros.testing import isolated_domain  # only ROS tests pay for the import

    with isolated_domain() as domain_id:
        yield domain_id
