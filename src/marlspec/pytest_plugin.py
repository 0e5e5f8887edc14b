"""The marlspec pytest plugin: a CI gate for third-party envs and agents.

Installed with marlspec (entry point ``pytest11``), it offers two fixtures::

    def test_my_env_conforms(marlspec_check_env):
        marlspec_check_env("my_pkg.envs:make_env")

    def test_my_agent_conforms(marlspec_check_agent):
        marlspec_check_agent("my_pkg.agents:make_agent", env="my_pkg.envs:make_env")

Each runs the check and fails the test with the rendered findings (clause IDs, locations and
reproducers) when the target does not conform; it returns the report when it does. A target
that cannot be loaded fails the test with the one-line reason.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from marlspec.conformance.report import Report

__all__ = ["marlspec_check_agent", "marlspec_check_env"]


def _gate(run: Callable[[], Report]) -> Report:
    from marlspec.conformance.render import render_text
    from marlspec.errors import LoadError

    reason: str | None = None
    try:
        report = run()
    except LoadError as err:
        reason = f"marlspec: {err}"
    if reason is not None:  # failing outside the except block keeps the chain out of the output
        pytest.fail(reason, pytrace=False)
    if not report.passed:
        pytest.fail(render_text(report), pytrace=False)
    return report


def _options(check: Callable[..., Any], target: Any, options: dict[str, Any]) -> None:
    """Fail the test in one line when ``options`` are not ``check``'s (a typo, an option of
    the other fixture), not with a ``TypeError`` traceback from inside marlspec."""
    import inspect

    try:
        inspect.signature(check).bind(target, **options)
    except TypeError as err:
        reason = f"marlspec: {check.__name__}() does not take these options: {err}"
    else:
        return
    pytest.fail(reason, pytrace=False)  # outside the except block: no chained traceback


@pytest.fixture
def marlspec_check_env() -> Callable[..., Report]:
    """``check(target, **options) -> Report``: certify an env, fail the test if it breaks a
    clause. Options are those of :func:`marlspec.conformance.check_env`."""

    def check(target: str | Callable[[], Any], **options: Any) -> Report:
        from marlspec.conformance.check import check_env

        _options(check_env, target, options)
        return _gate(lambda: check_env(target, **options))

    return check


@pytest.fixture
def marlspec_check_agent() -> Callable[..., Report]:
    """``check(agent, env=None, **options) -> Report``: certify an agent factory, fail the test
    if it breaks a clause. Options are those of :func:`marlspec.conformance.check_agent`."""

    def check(agent: str, env: str | None = None, **options: Any) -> Report:
        from marlspec.conformance.agent_check import check_agent

        _options(check_agent, agent, {"env": env, **options})
        return _gate(lambda: check_agent(agent, env=env, **options))

    return check
