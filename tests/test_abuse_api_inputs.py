"""Abuse of the Python API: a meaningless target or bound is one LoadError line, before any work.

The CLI refuses ``--timeout 1e7`` while parsing (at most ``MAX_SECONDS``); the API took the same
bound as a plain argument and ended in a raw ``OverflowError`` from the wait on the env's child
(``poll`` takes at most about 24 days), and ``check_env(None)`` in a raw ``ValueError`` from the
env host. None of these tests starts a child.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from marlspec.conformance import check_agent, check_env, replay_reproducer
from marlspec.conformance.script import Reproducer
from marlspec.errors import LoadError

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = f"{ROOT / 'conformance' / 'envs' / 'reference.py'}:ReferenceEnv"
MAX_SECONDS = 1e6
"""``marlspec check --timeout``'s longest bound (``options.MAX_SECONDS``, the API's too)."""


def refused(call, *args, **kwargs) -> str:
    with pytest.raises(LoadError) as caught:
        call(*args, **kwargs)
    message = str(caught.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("target", [None, 3, b"reference.py:ReferenceEnv", Path("reference.py")])
def test_a_target_that_is_neither_a_string_nor_a_factory_is_one_line(target):
    assert "target=" in refused(check_env, target)


@pytest.mark.parametrize(
    "options",
    [
        {"timeout": 1e7},
        {"timeout": MAX_SECONDS * 2},
        {"timeout": 10**400},
        {"build_timeout": 1e300},
        {"build_timeout": 10**400},
    ],
    ids=["timeout-1e7", "timeout-2-max", "timeout-huge-int", "build-1e300", "build-huge-int"],
)
def test_a_bound_longer_than_the_clis_is_one_line(options):
    assert next(iter(options)) in refused(check_env, REFERENCE, **options)


def test_the_longest_bound_the_cli_takes_is_the_apis():
    from marlspec import cli
    from marlspec.conformance import options

    assert cli._MAX_SECONDS == options.MAX_SECONDS == MAX_SECONDS  # one bound for both


def test_check_agent_refuses_a_bound_longer_than_the_clis_in_one_line():
    assert "timeout" in refused(check_agent, "x:y", timeout=1e7)


def test_an_action_budget_is_bounded_in_its_own_unit():
    assert "action_budget_ms" in refused(check_agent, "x:y", action_budget_ms=MAX_SECONDS * 2e3)


@pytest.mark.parametrize("timeout", [1e7, float("nan"), 0])
def test_a_replay_refuses_a_meaningless_bound_in_one_line(timeout):
    repro = Reproducer(REFERENCE, 0, ((),), "TC-5")
    assert "timeout" in refused(replay_reproducer, repro, timeout=timeout)
