"""Errors of the ROS 2 connector: each a ``MarlspecError``, most with a clause to blame.

A milestone that is not reached in time is a :class:`~marlspec.errors.StepTimeout` (clause TO-1),
so the trainer reports it through ``on_exception`` and recovers by rebuilding the env from its
factory; a graph that does not match the configuration is a
:class:`~marlspec.errors.ContractViolation` with a ROS-4 finding, raised when the env is built.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from marlspec.checks.findings import Finding
from marlspec.errors import ContractViolation, LoadError, MarlspecError, StepTimeout

__all__ = ["CommitTimeout", "RosGraphError", "RosUnavailable", "SimExited", "SimStartError"]


class RosUnavailable(LoadError):
    """rclpy (or a message package) cannot be imported."""

    def __init__(self, missing: str) -> None:
        self.missing = missing
        super().__init__(
            f"the ROS 2 connector needs {missing}, which is not importable: "
            "install marlspec[ros] (pip install 'marlspec[ros]')"
        )


class RosGraphError(ContractViolation):
    """The ROS graph does not offer what the configuration names (ROS-4)."""

    def __init__(self, findings: Sequence[Finding]) -> None:
        super().__init__(findings)


class CommitTimeout(StepTimeout):
    """A reset or step did not reach its commit milestone within its bound (TO-1).

    Attributes:
        call: ``"reset"`` or ``"step"``.
        timeout: the bound in seconds.
        target: the commit every waited-for agent had to reach.
        missing: the agents whose observation had not reached it, with the newest commit seen
            for each (``None``: nothing received).
        detail: what the graph looked like when the bound expired.
    """

    def __init__(
        self,
        call: str,
        timeout: float,
        target: int | None,
        missing: Mapping[str, int | None],
        detail: str = "",
    ) -> None:
        super().__init__(call, timeout)
        self.target = target
        self.missing = dict(missing)
        self.detail = detail
        seen = ", ".join(
            f"{agent} ({'nothing received' if commit is None else f'newest commit {commit}'})"
            for agent, commit in self.missing.items()
        )
        goal = "an observation" if target is None else f"an observation with commit >= {target}"
        if seen:
            message = f"env.{call}() waited {timeout:g} s for {goal} from {seen}"
            message += f"; {detail}" if detail else ""
        else:  # no robot to blame: a service that did not answer, say
            message = f"env.{call}() gave up after {timeout:g} s" + (
                f": {detail}" if detail else ""
            )
        self.args = (message,)


class SimExited(StepTimeout):
    """The sim process the env owns exited: no milestone can be reached any more (TO-1).

    A ``StepTimeout``, so the trainer handles it like a hung sim: it reports it and rebuilds the
    env (and with it a fresh sim) from the factory.

    Attributes:
        returncode: the exit status of the sim process (negative: killed by that signal).
        pid: its process id.
    """

    def __init__(self, call: str, timeout: float, pid: int, returncode: int, tail: str) -> None:
        super().__init__(call, timeout)
        self.pid = pid
        self.returncode = returncode
        how = f"was killed by signal {-returncode}" if returncode < 0 else f"exited ({returncode})"
        last = f"; its last output: {tail}" if tail else ""
        self.args = (f"env.{call}(): the sim process (pid {pid}) {how}{last}",)


class SimStartError(MarlspecError):
    """The sim process did not start or did not report ready within its bound."""
