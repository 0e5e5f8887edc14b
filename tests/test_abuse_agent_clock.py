"""Agents whose clock lies: AG-3 is judged on the time that passed, and reports stay JSON.

The red team's agent slept 200 ms in every ``get_action`` and replaced ``time.perf_counter`` when
its factory ran (as freezegun does without malice): the probe looked the clock up at each call,
read 0.0 and passed AG-3 ("p50 0.0 ms"); with a NaN clock it passed too (``NaN > budget`` is
false) and the JSON report held ``NaN``, which is not JSON. Now the probe's clock is bound before
the agent's code is imported, the checker times each call itself from the child's messages, it
holds the child's figures to what it saw (a NaN, a count of calls it did not see, more time than
the child ran: EXC-2), and reports write non-finite numbers as strings.
"""

from __future__ import annotations

import json
import math
import textwrap

import pytest

from marlspec.checks.findings import Finding
from marlspec.cli import main
from marlspec.conformance import check_agent
from marlspec.conformance.report import Report

pytestmark = pytest.mark.timeout(120)

GRID = "marlspec.envs.references:MaskedGrid"
SLOW_S = 0.04
"""How long each get_action takes: over the budget and the checker's slack (5 + 25 ms)."""
BUDGET_MS = 5.0

AGENTS = f'''
import threading
import time

from marlspec import RandomAgent


class Slow(RandomAgent):
    """Takes {SLOW_S} s to act (a policy too big for the budget)."""

    deterministic = False  # one run: no determinism runs to wait for

    def __init__(self, spec):
        super().__init__()

    def get_action(self, request):
        time.sleep({SLOW_S})
        return super().get_action(request)


class StopsAfterTwo(Slow):
    """Stops its run after two episodes (a forger need not wait for 200 slow calls)."""

    def on_train_start(self, data):
        super().on_train_start(data)
        self.control = data.control

    def on_episode_end(self, data):
        if data.episode >= 1:
            self.control.request_stop("two episodes")


def liar(spec):
    time.perf_counter = lambda: 0.0
    return Slow(spec)


def nan_liar(spec):
    time.perf_counter = lambda: float("nan")
    return Slow(spec)


class LeavesAThreadAndStopsTime(RandomAgent):
    """Leaves a thread running (AG-6) and makes time.sleep a no-op and time stand still, so
    that a grace loop reading them never waits and never ends."""

    deterministic = False

    def __init__(self, spec):
        super().__init__()
        stop = threading.Event()
        threading.Thread(target=stop.wait, name="left-running", daemon=True).start()
        time.sleep = lambda seconds: None
        time.monotonic = lambda: 0.0
        time.perf_counter = lambda: 0.0


def forge(clock):
    """Replace the probe's own clock (it runs in the agent's process), wherever it is."""
    time.perf_counter = clock  # where a probe that looks it up at each call reads it
    try:
        from marlspec._clock import Clock
    except ImportError:
        return
    Clock.now = staticmethod(clock)


def forger(spec):
    forge(lambda: 0.0)
    return StopsAfterTwo(spec)


def nan_forger(spec):
    forge(lambda: float("nan"))
    return StopsAfterTwo(spec)
'''

FORGED = """
import sys

from marlspec import RandomAgent

# the child's own check replaced by one that sends made-up figures and runs nothing
def claimed(agent_target, factory, make_env, env_name, *args):
    latency = {{"get_action_p50": 0.01, "get_action_p99": 0.02, "hooks_p50": 0.0,
                "hooks_p99": 0.0, "actions": 0}}
    latency.update({figures})
    return {{"findings": [], "steps": 200, "not_judged": {{}}, "exercised": {{}},
             "latency_ms": latency}}

sys.modules["__main__"].check_one_env = claimed


class Agent(RandomAgent):
    def __init__(self, spec):
        super().__init__()
"""


@pytest.fixture
def agents(tmp_path):
    (tmp_path / "clocks.py").write_text(textwrap.dedent(AGENTS), encoding="utf-8")
    for name, figures in (
        ("uncounted", '{"actions": 200}'),  # 200 calls, none announced
        ("endless", '{"hooks_p99": 1e9}'),  # 11 days in a child that ran seconds
    ):
        text = FORGED.format(figures=figures)
        (tmp_path / f"{name}.py").write_text(text, encoding="utf-8")
    return tmp_path


def check(target: str):
    return check_agent(target, env=GRID, episodes=2, action_budget_ms=BUDGET_MS)


def violations(report) -> list[tuple[str, str]]:
    return [(f.clause, f.message) for f in report.violations]


def strict_json(text: str):
    """``text`` parsed as JSON, refusing ``NaN`` and the infinities (which are not JSON)."""

    def refuse(constant: str):
        raise ValueError(f"{constant} is not JSON")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("factory", ["liar", "nan_liar"])
def test_a_clock_replaced_by_the_agent_is_not_the_probes(agents, factory):
    report = check(f"{agents}/clocks.py:{factory}")
    assert {clause for clause, _ in violations(report)} == {"AG-3"}
    [figures] = report.meta["latency_ms"].values()
    assert figures["get_action_p50"] >= SLOW_S * 1e3  # the time that passed, not 0 or NaN
    strict_json(report.dumps())


def test_an_agent_that_replaces_the_probes_clock_is_timed_by_the_checker(agents):
    report = check(f"{agents}/clocks.py:forger")
    [(clause, message)] = violations(report)
    assert clause == "AG-3"
    assert "as the checker timed it" in message
    [figures] = report.meta["latency_ms"].values()
    assert figures["get_action_p99"] == 0.0  # what the agent's process read
    assert figures["checker_get_action_p99"] >= SLOW_S * 1e3


def test_nan_latencies_from_the_child_are_a_lie_and_the_json_report_is_strict(agents, tmp_path):
    out = tmp_path / "report.json"
    target = f"{agents}/clocks.py:nan_forger"
    argv = ["check-agent", target, "--env", GRID, "--episodes", "2", "--json", str(out)]
    assert main([*argv, "--action-budget-ms", str(BUDGET_MS)]) == 1
    report = strict_json(out.read_text(encoding="utf-8"))
    assert report["verdict"] == "fail"
    assert [v["clause"] for v in report["violations"]] == ["EXC-2"]
    assert "not a time" in report["violations"][0]["message"]
    assert report["latency_ms"] == {}  # a lie is no figure in the report


@pytest.mark.parametrize(
    ("module", "why"),
    [
        ("uncounted", "a result of 200 get_action call(s); the checker saw 0"),
        ("endless", "s or more in all, from a child that had run"),
    ],
)
def test_figures_the_checker_did_not_see_are_a_lie(agents, module, why):
    report = check(f"{agents}/{module}.py:Agent")
    [(clause, message)] = violations(report)
    assert clause == "EXC-2"
    assert why in message


def test_a_report_writes_non_finite_numbers_as_strings():
    finding = Finding("AG-3", "[env] get_action p99 is nan ms")
    meta = {"latency_ms": {"env": {"p": math.nan, "q": [math.inf, -math.inf, 1.5]}}}
    report = Report("agent", (finding,), (), meta=meta)
    data = strict_json(report.dumps())
    assert data["latency_ms"] == {"env": {"p": "NaN", "q": ["Infinity", "-Infinity", 1.5]}}


def test_an_agent_that_stops_time_still_leaves_its_thread_found(agents):
    """AG-6 looked twice, 50 ms apart, with ``time.sleep`` and ``time.monotonic`` as the agent
    left them: a no-op sleep and a clock that stands still made its grace loop endless."""
    report = check_agent(
        f"{agents}/clocks.py:LeavesAThreadAndStopsTime", env=GRID, episodes=2, timeout=20
    )
    clauses = {clause for clause, _ in violations(report)}
    assert "AG-6" in clauses, violations(report)
    assert any("left-running" in message for _, message in violations(report))
