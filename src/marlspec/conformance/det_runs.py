"""The determinism runs' instances and agents: what those runs see besides their recordings.

:func:`~marlspec.checks.determinism.check_determinism` compares recordings and runs the trainer
without validators. The check hands it the instances and agents of a :class:`DetRuns`: each
run's agent (:class:`WatchingAgent`) replays the script, runs the transition and space
validators on every reset and step as the search's runs do (one
:class:`~marlspec.checks.fused.StepChecks`, in collect mode), and at the run's end takes what
its finding log holds: those validators' findings and the API, TC-6 and TC-7 findings the env's
child sent, and those of a contract violation that ended the run (an outcome the adapter could
not build on), each marked with the run it came from. A clause that only an instance reset more
often than a search run's meets (a NaN reward from its fifth reset) is then its own finding,
not a PASS, nor only DET-2's "rewards differ".
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import Any

from marlspec.checks.exceptions import exception_findings
from marlspec.checks.findings import Finding
from marlspec.checks.fused import StepChecks
from marlspec.contracts.records import AgentId, ExceptionInfo, ResetData, StepData
from marlspec.errors import ContractViolation
from marlspec.trainer.current import CurrentEnv

from .acting import ScriptAgent
from .remote import RemoteAdapter

__all__ = ["DetRuns", "WatchingAgent", "run_labels"]


def run_labels(seed: int, hash_seed: str) -> tuple[str, ...]:
    """What each run of :func:`~marlspec.checks.determinism.check_determinism` is, in its order
    (instance A with ``seed``, in the process started with ``hash_seed``; then instance B with
    ``seed``, again with ``seed``, with another seed, and twice with seed 0)."""
    return (
        f"instance A, seed {seed}, in a process of its own with PYTHONHASHSEED={hash_seed}",
        f"instance B, seed {seed}",
        f"instance B reset again with seed {seed}",
        "instance B with another seed (DET-3's run)",
        "instance B reset with seed 0",
        "instance B reset with seed 0 again, at once",
    )


_SCRIPTED_RUNS = 4
"""The runs that replay the script (A's and B's first three); the two runs with seed 0 after
them act with :class:`~.acting.ScriptAgent`'s seeded actions past a script's end, which honour
action masks: the script's actions belong to episodes of another seed, where a masked game
may refuse them (as it may in DET-3's run)."""


class WatchingAgent(ScriptAgent):
    """Replays a script (as :class:`~.acting.ScriptAgent`) and validates what it is handed.

    Args:
        episodes: the script.
        env: the run's instance; its finding log, the trainer's once bound, gets the
            validators' findings, with the trainer's episode and step.
        label: the run, as the findings say where they were seen.
        sink: where the run's findings go at its end.
        raised: where the contract violations the run's findings include go.
    """

    def __init__(
        self,
        episodes: tuple[tuple[Mapping[AgentId, Any], ...], ...],
        env: RemoteAdapter,
        label: str,
        sink: list[Finding],
        raised: list[BaseException],
    ) -> None:
        super().__init__(episodes)
        self._env = env
        self._label = label
        self._sink = sink
        self._raised = raised
        self._violated: list[Finding] = []
        self._checks: StepChecks | None = None

    def on_train_start(self, data: Any) -> None:
        super().on_train_start(data)
        self._checks = StepChecks(self._env.log, self._env.spec, CurrentEnv(self._env))

    def on_reset(self, data: ResetData) -> None:
        if self._checks is not None:
            self._checks.on_reset(data)
        super().on_reset(data)

    def after_step(self, data: StepData) -> None:
        if self._checks is not None:
            self._checks.after_step(data)
        super().after_step(data)

    def on_exception(self, data: ExceptionInfo) -> None:
        if isinstance(data.error, ContractViolation):  # the env's outcome broke a clause
            self._raised.append(data.error)
            self._violated += exception_findings([data])

    def on_train_end(self, data: Any) -> None:
        where = f" (in the determinism runs: {self._label})"
        own = getattr(self, "findings", ())  # what a script agent finds itself, if anything
        found = (*self._env.log.findings, *self._violated, *own)
        self._sink.extend(replace(f, message=f.message + where) for f in found)


class DetRuns:
    """The instances and agents of one ``check_determinism`` call, and what its runs found.

    ``check_determinism`` builds instance A and runs it, then builds instance B and runs it five
    times; each run asks for its agent after its instance is built (its documented order).

    Args:
        episodes: the script every run replays.
        first: builds instance A (in the second env process).
        rest: builds instance B.
        labels: each run, in that order (:func:`run_labels`).
    """

    def __init__(
        self,
        episodes: tuple[tuple[Mapping[AgentId, Any], ...], ...],
        first: Callable[[], RemoteAdapter],
        rest: Callable[[], RemoteAdapter],
        labels: Sequence[str],
    ) -> None:
        self._episodes = episodes
        self._first = first
        self._rest = rest
        self._labels = tuple(labels)
        self._runs = 0
        self.made: list[RemoteAdapter] = []
        self.findings: list[Finding] = []
        """Every run's findings so far, marked with its run (also of a run that raised)."""
        self._raised: list[BaseException] = []

    def reported(self, error: BaseException) -> bool:
        """Whether ``error`` (or the error a ``LoadError`` wraps) is a contract violation whose
        findings :attr:`findings` holds already."""
        cause = error.__cause__ if error.__cause__ is not None else error
        return any(cause is e or error is e for e in self._raised)

    def instance(self) -> RemoteAdapter:
        """The next instance: A first, B after."""
        self.made.append(self._first() if not self.made else self._rest())
        return self.made[-1]

    def agent(self) -> WatchingAgent:
        """The next run's agent, watching the last instance built."""
        label = self._labels[min(self._runs, len(self._labels) - 1)]
        episodes = self._episodes if self._runs < _SCRIPTED_RUNS else ()
        self._runs += 1
        return WatchingAgent(episodes, self.made[-1], label, self.findings, self._raised)
