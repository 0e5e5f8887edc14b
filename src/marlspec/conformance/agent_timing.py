"""The clocks of AG-3 and AG-4, and the checker's hold on the latencies the agent's child sends.

The probe times the agent in the agent's own process, so what it measures is what the agent lets
it read. Two things keep that honest:

* The probe reads :class:`~.clock.Clock`, which the child imports (with this module) before any
  of the agent's code, and which an agent (or a library such as freezegun) that replaces
  ``time.perf_counter`` leaves alone.
* :class:`CallTimes`, in the checking process, times each ``get_action`` and step hook of the
  run itself, from the child's message before the call to the one after it, as they come. Its
  p99 is judged against the budget plus :data:`CHECKER_SLACK_S` (AG-3, AG-4: an agent that
  still reaches the probe's clock is timed by the checker), and it holds the child's figures to
  what it saw: latencies that are not finite non-negative numbers, a count of calls other than
  the checker counted, or more time than the child has been running are a lie on the checker's
  channel (the child is killed: EXC-2), never a figure in the report.
"""

from __future__ import annotations

import math
from typing import Any

from marlspec._clock import Clock
from marlspec.checks.findings import Finding

__all__ = ["CHECKER_SLACK_S", "FIGURES", "CallTimes", "latency_shape", "percentile"]

CHECKER_SLACK_S = 0.025
"""What the checker's own timing of a call may add to it, s: the trip of two messages and the
checking process's own scheduling (about 10 ms at the p99 on a loaded 2-core machine, while the
child measured under 1 ms). The checker's p99 fails AG-3 or AG-4 only past the budget plus this,
so that its noise fails no honest agent near the budget; the child's p99 is judged exactly."""

FIGURES = ("get_action_p50", "get_action_p99", "hooks_p50", "hooks_p99")
"""The latencies (ms) of each env's ``latency_ms`` in the child's result and the report."""

_STEP_HOOKS = frozenset({"before_step", "after_step"})
"""The hooks whose time between two ``get_action`` calls AG-4 judges."""


def percentile(values: list[float], q: float) -> float:
    """The ``q`` quantile of ``values``, one of them (nearest rank; 0.0 for none)."""
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[_rank(len(ordered), q)]


def _rank(count: int, q: float) -> int:
    return min(count - 1, round(q * (count - 1)))


def _number(value: Any) -> bool:
    return type(value) in (int, float) and math.isfinite(value) and value >= 0


def latency_shape(latency: dict[Any, Any]) -> str | None:
    """What is wrong with a result's ``latency_ms`` on its own (``None``: nothing): every figure
    a finite number, 0 or more, each p50 at most its p99, and ``actions`` a count."""
    for key in FIGURES:
        if not _number(latency.get(key)):
            return f"a result whose latency {key!r} is {latency.get(key)!r}, not a time"
    for p50, p99 in (FIGURES[:2], FIGURES[2:]):
        if latency[p50] > latency[p99]:
            return f"a result whose latency {p50!r} is over its {p99!r}"
    actions = latency.get("actions")
    if type(actions) is not int or actions < 0:
        return f"a result whose count of actions is {actions!r}"
    return None


class CallTimes:
    """The checker's own timing of one agent child's calls, from its messages (see the module's
    docstring), judging ``budget_s``: :meth:`take` every message as it comes."""

    def __init__(self, budget_s: float) -> None:
        self.budget_s = budget_s
        self.born = Clock.now()
        """Before the child started: every call it makes comes after."""
        self.claimed_s = 0.0
        """What the child's results so far say its agent spent (at least)."""
        self.begin()

    def begin(self) -> None:
        """A new env: nothing timed yet."""
        self.running = False
        self.reported: set[str] = set()
        """The clauses of the env's findings from the child (its own AG-3 and AG-4)."""
        self.act_s: list[float] = []
        self.hook_s: list[float] = []
        self._since_act = 0.0
        self._open: tuple[str, float] | None = None

    def take(self, message: tuple[Any, ...], now: float) -> str | None:
        """Take one message of the child (shaped: ``_message_shape``), read at ``now``
        (``Clock.now``); what is wrong with it, if anything: the probe's call and done messages
        come in pairs during the run, and a result's figures must be possible (:meth:`lie`).
        A result gets the checker's findings and figures (:meth:`judge`)."""
        kind = message[0]
        if kind == "env":
            self.begin()
        elif kind == "findings":
            self.reported |= {f.clause for f in message[2]}
        elif kind == "result":
            wrong = self.lie(message[2]["latency_ms"], now)
            if wrong is None:
                message[2]["findings"] += self.judge(message[1], message[2]["latency_ms"])
            return wrong
        elif kind == "phase":
            self.running = message[1] == "run"
        elif self.running and kind == "call":
            if self._open is not None:
                return f"a {message[1]!r} call while its {self._open[0]!r} had not returned"
            if message[1] == "get_action" and self._since_act:
                self.hook_s.append(self._since_act)
                self._since_act = 0.0
            self._open = (message[1], now)
        elif self.running and kind == "done":
            if self._open is None:
                return "a 'done' for no call"
            name, start = self._open
            self._open = None
            if name == "get_action":
                self.act_s.append(now - start)
            elif name in _STEP_HOOKS:
                self._since_act += now - start
        return None

    def lie(self, latency: dict[str, Any], now: float) -> str | None:
        """Why the env's figures (``latency_ms``, shaped: :func:`latency_shape`) cannot be what
        happened, read at ``now`` (``None``: they can): another count of calls than the checker
        saw, or more time, with this child's earlier envs, than the child has been running."""
        calls = len(self.act_s)
        if latency["actions"] != calls:
            return f"a result of {latency['actions']} get_action call(s); the checker saw {calls}"
        # at least this many calls took p99 or more, and this many more p50 or more; and one
        # hook interval p99 or more (none when p99 is 0); less what rounding to 1 us may add
        slow, middling = (
            (calls - _rank(calls, 0.99), _rank(calls, 0.99) - _rank(calls, 0.5))
            if calls
            else (0, 0)
        )
        at_least_ms = slow * latency["get_action_p99"] + middling * latency["get_action_p50"]
        at_least_ms += latency["hooks_p99"]
        self.claimed_s += max(0.0, at_least_ms / 1e3 - 1e-6 * (calls + 1))
        if self.claimed_s > now - self.born + 1e-3:
            return (
                f"latencies of {self.claimed_s:.3f} s or more in all, from a child that had run "
                f"{now - self.born:.3f} s"
            )
        return None

    def judge(self, env_name: str, latency: dict[str, Any]) -> list[Finding]:
        """AG-3 and AG-4 from the checker's timings of the env's run, where the child's own
        findings have none; ``latency`` (the child's figures, in the report) gets the checker's
        p99s (``checker_get_action_p99``, ``checker_hooks_p99``, ms)."""
        found = []
        act, hooks = percentile(self.act_s, 0.99), percentile(self.hook_s, 0.99)
        latency["checker_get_action_p99"] = round(act * 1e3, 3)
        latency["checker_hooks_p99"] = round(hooks * 1e3, 3)
        budget_s = self.budget_s
        bound_s = budget_s + CHECKER_SLACK_S
        if "AG-3" not in self.reported and act > bound_s:
            found.append(
                Finding(
                    "AG-3",
                    f"[{env_name}] get_action p99 is {act * 1e3:.1f} ms as the checker timed it "
                    f"(from the child's message before each call to the one after it), over the "
                    f"{budget_s * 1e3:g} ms budget and the {CHECKER_SLACK_S * 1e3:g} ms the "
                    "messages may add; the agent's own process measured p99 "
                    f"{latency['get_action_p99']:g} ms (a clock the agent replaced reads so)",
                )
            )
        if "AG-4" not in self.reported and hooks > bound_s:
            found.append(
                Finding(
                    "AG-4",
                    f"[{env_name}] the agent's step hooks take p99 {hooks * 1e3:.1f} ms between "
                    f"two actions as the checker timed them, over the {budget_s * 1e3:g} ms "
                    f"budget and the {CHECKER_SLACK_S * 1e3:g} ms the messages may add (the "
                    f"agent's own process measured p99 {latency['hooks_p99']:g} ms): "
                    "learn in a background thread",
                )
            )
        return found
