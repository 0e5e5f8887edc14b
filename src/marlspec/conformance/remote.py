"""The env under test in a child process: every call bounded, crashes and hangs contained.

:class:`EnvHost` owns one child process that builds env instances from the target and serves
``reset``/``step`` over a socket. :meth:`EnvHost.make` returns a :class:`RemoteAdapter` for a
fresh instance; the trainer uses it like a local adapter. The child runs marlspec's own adapter
next to the env, so the edge checks (API clauses, the TC-6 and TC-7 probe, SP-2 and SP-5) see
the raw objects; their findings travel back with each outcome.

The child is a fresh interpreter (``python -m marlspec.conformance.remote``) supervised by a
:class:`~.child.Child`: in its own session, so killing it also kills whatever the env started,
and nothing of the caller's ``__main__`` is re-imported. The parent waits at most ``timeout``
seconds for each reply. A call that does not return in time kills the child
(:class:`~marlspec.errors.StepTimeout`); a child that dies raises
:class:`~marlspec.errors.EnvCrashed`. Either way the next :meth:`EnvHost.make` starts a new
child. What the env prints goes to a log file, never to the checker's stdout.
"""

from __future__ import annotations

import contextlib
import gc
import os
import pickle
import sys
import tempfile
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from marlspec.checks.determinism import holds_random_generator
from marlspec.checks.findings import Finding, FindingLog, Mode
from marlspec.checks.spaces import stability_findings
from marlspec.contracts.env_spec import EnvSpec
from marlspec.contracts.records import AgentId
from marlspec.envs.base import AdapterBase, ResetOutcome, StepOutcome, WindowedIntegrityProbe
from marlspec.errors import ContractViolation, EnvCrashed, LoadError, RemoteError, StepTimeout

from .child import Child, ChildDied, ChildRefused, ChildTimeout, attach
from .global_random import OWN, GlobalDraws
from .targets import import_label, refuse_adapter
from .transfer import portable_spec, send_transferable

__all__ = ["EnvHost", "RemoteAdapter"]

_STARTUP_TIMEOUT = 60.0
CHECK_PROBE_DEPTH = 4
"""The env child's integrity window (:class:`WindowedIntegrityProbe`): TC-7 compares this many
earlier outcomes at each step (a buffer reused every second to fourth step is seen too), and
TC-6 compares each mutable action again after each of the next this many calls (the trainer's
strict probe looks one step or call back for both)."""
_BUILDS = frozenset({"make", "make_fresh"})
"""The requests that build an instance (``make_fresh``: the one API-7's probe steps)."""
BUILD_TIMEOUT = 30.0
"""The least bound of building an env instance, s, whatever the per-call ``timeout``: a ROS
target starts a sim and waits for its graph (its own connect bound, then stopping the sim when
the graph is wrong), which passed 10 s on two busy cores and turned the target's own clear error
(ROS-4) into "did not return within"."""


# -- the child ---------------------------------------------------------------------------


def _error_payload(err: BaseException) -> dict[str, Any]:
    notes = getattr(err, "__notes__", None)
    payload: dict[str, Any] = {
        "type": type(err).__name__,
        "message": str(err),
        "notes": [str(n) for n in notes] if isinstance(notes, list | tuple) else [],
        "traceback": "".join(traceback.format_exception(err))[-4000:],
    }
    if isinstance(err, ContractViolation):
        payload["findings"] = list(err.findings)
    return payload


class _Worker:
    """Child side: builds env instances and answers requests."""

    def __init__(self, factory: Callable[[], Any]) -> None:
        from marlspec.envs import adapt

        self._adapt = adapt
        self._factory = factory
        self._log = FindingLog(Mode.COLLECT)
        self._adapter: Any = None
        self._spec: EnvSpec | None = None
        self._fresh: tuple[Any, EnvSpec] | None = None
        self._draws = GlobalDraws()  # DET-3: whether the env draws from a global generator

    def _drain(self) -> list[Finding]:
        found = list(self._log.findings)
        self._log.clear()
        return found

    def make(self) -> EnvSpec:
        if self._adapter is not None:
            try:
                self._adapter.close()
            except BaseException:  # the instance is replaced anyway (in the child, any exit)
                self._adapter = None
        gc.unfreeze()  # what earlier instances and the check's records held may go now
        try:
            env = self._factory()
        except Exception as err:
            raise LoadError(f"the env factory raised {type(err).__name__}: {err}") from err
        refuse_adapter(env)
        probe = WindowedIntegrityProbe(self._log, CHECK_PROBE_DEPTH)
        self._adapter = self._adapt(env, self._log, probe)
        self._spec = self._adapter.spec
        # the heap's one full collection now, the rest frozen: the interpreter's own (20-42 ms
        # in a fresh child) would otherwise fall inside an episode, and a timer-driven env that
        # misses its tick there differs from run to run through the checker's pause
        gc.collect()
        gc.freeze()
        return self._spec

    def make_fresh(self) -> None:
        """Build the instance :meth:`step_before_reset` steps (its own request: building is
        bounded as building, the step as a call)."""
        env = self._factory()
        refuse_adapter(env)
        self._fresh = (env, self._adapt(env, FindingLog(Mode.COLLECT)).spec)

    def step_before_reset(self) -> bool:
        """Whether stepping the fresh, never reset instance raised (:meth:`close_fresh` closes
        it: its own request, so that a close() that hangs is a close() that hangs)."""
        if self._fresh is None:
            raise RuntimeError("no fresh instance (make_fresh() first)")
        env, spec = self._fresh
        agents = spec.possible_agents[:1] if spec.kind == "aec" else spec.possible_agents
        try:
            actions = {a: spec.action_spaces[a].sample() for a in agents}
            env.step(actions[agents[0]] if spec.kind != "parallel" else actions)
        except BaseException:  # any exception is the expected answer
            return True
        return False

    def close_fresh(self) -> None:
        """Close the fresh instance (a never-reset env may not close cleanly: not reported)."""
        fresh, self._fresh = self._fresh, None
        if fresh is not None:
            with contextlib.suppress(BaseException):
                fresh[0].close()

    def random_generator(self) -> str:
        """Where the current env instance draws its randomness from, for DET-3: ``OWN`` when it
        holds a generator, else the global generator the env drew from in this process (numpy's
        or ``random``'s), else ``""``."""
        if self._adapter is None:
            raise RuntimeError("no env instance (make() first)")
        if holds_random_generator(self._adapter.raw):
            return OWN
        return self._draws.look()

    def call(self, name: str, args: tuple[Any, ...]) -> Any:
        adapter, spec = self._adapter, self._spec
        if adapter is None or spec is None:
            raise RuntimeError("no env instance (make() first)")
        if name == "reset":  # the global generators' draws since the last look, then reset's
            self._draws.look()
            outcome: ResetOutcome | StepOutcome = adapter.reset(*args)
            self._draws.look()
        elif name == "step":
            outcome = adapter.step(*args)
        elif name == "close":
            adapter.close()
            self._adapter = None
            return None
        else:
            raise RuntimeError(f"unknown call {name!r}")
        self._log.report(stability_findings(spec, adapter, outcome.active))
        return outcome


def _serve(conn: Any, target: str | None, factory_bytes: bytes | None) -> None:
    """Serve requests on ``conn`` until told to quit (runs in the child).

    The child says ``loading`` once marlspec's own imports are done, so the parent bounds the
    target's import alone (by the call timeout), then ``ready`` once the target is resolved.
    """
    # ours (and the PettingZoo and Gymnasium they import) before the target's bound starts
    from marlspec.conformance.targets import env_factory, load_in_child
    from marlspec.envs import references as _references  # noqa: F401

    conn.send(("loading", None, []))
    try:
        if target is not None:
            factory = load_in_child(target, env_factory)
        else:
            factory = pickle.loads(factory_bytes or b"")  # noqa: S301 - our parent's own bytes
        worker = _Worker(factory)
    except BaseException as err:
        conn.send(("error", _error_payload(err), []))
        return
    conn.send(("ready", None, []))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        kind, args = request
        if kind == "quit":
            return
        try:
            if kind == "make":  # the spaces as gymnasium's own: no user class crosses
                result: Any = portable_spec(worker.make())
            elif kind == "make_fresh":
                worker.make_fresh()
                result = None
            elif kind == "step_before_reset":
                result = worker.step_before_reset()
            elif kind == "close_fresh":
                worker.close_fresh()
                result = None
            elif kind == "random_generator":
                result = worker.random_generator()
            else:
                result = worker.call(kind, args)
            if kind in ("reset", "step"):  # what the env returned: any value, any type
                send_transferable(conn, ("ok", result, worker._drain()))
            else:
                conn.send(("ok", result, worker._drain()))
        except BaseException as err:
            conn.send(("error", _error_payload(err), worker._drain()))


def _child_main(argv: list[str]) -> None:
    """``python -m marlspec.conformance.remote FD LOG (target TARGET | factory PICKLE)``."""
    conn, (how, what) = attach(argv)
    if how == "target":
        _serve(conn, what, None)
    else:
        _serve(conn, None, Path(what).read_bytes())


# -- the parent --------------------------------------------------------------------------


_RESULTS: dict[str, type | tuple[type, ...]] = {
    "make": EnvSpec,
    "make_fresh": type(None),
    "step_before_reset": bool,
    "close_fresh": type(None),
    "random_generator": str,
    "reset": ResetOutcome,
    "step": StepOutcome,
    "close": type(None),
}
"""What an ``ok`` reply to each request carries."""


def _reply_shape(call: str | None) -> Callable[[Any], str | None]:
    """The check of a reply to ``call`` (``None``: the start-up messages)."""

    def shape(message: tuple[Any, ...]) -> str | None:
        if len(message) != 3:
            return f"a reply of {len(message)} parts, not 3"
        status, payload, findings = message
        if type(findings) is not list or not all(type(f) is Finding for f in findings):
            return "a reply whose findings are not a list of findings"
        if status == "error":
            fields = ("type", "message", "traceback") if call is not None else ("type", "message")
            if type(payload) is not dict or not all(type(payload.get(k)) is str for k in fields):
                return "an error reply without the error's type, message and traceback"
            notes, refused = payload.get("notes", []), payload.get("findings", [])
            if type(notes) is not list or not all(type(n) is str for n in notes):
                return "an error reply whose notes are not strings"
            if type(refused) is not list or not all(type(f) is Finding for f in refused):
                return "an error reply whose findings are not findings"
            return None
        if call is None:
            return None if status in ("loading", "ready") else f"a {status!r} message at start-up"
        if status != "ok":
            return f"a {status!r} reply to {call}"
        wanted = _RESULTS.get(call)
        if wanted is not None and not isinstance(payload, wanted):
            return f"a {type(payload).__name__} for the result of {call}"
        return None

    return shape


class UntransferableValue(EnvCrashed):
    """The env's process sent a value the checker's process does not load (one past the
    child's pickler, which sends any other as a placeholder): it was stopped, and its call
    failed for that value, not because the process died."""

    def __init__(self, call: str, exitcode: int | None, reason: str) -> None:
        super().__init__(call, exitcode)
        self.args = (
            f"{call}() returned a value that is not transferable to the checker's process "
            f"({reason.removeprefix('it sent a value that is not transferable: ')}); marlspec "
            "stopped the env's process",
        )


class EnvHost:
    """Hosts env instances in a child process, started on first use and after each loss.

    Args:
        target: an env target string (resolved in the child), or ``None`` with ``factory``.
        factory: a picklable zero-argument factory (used when ``target`` is ``None``).
        timeout: bound in seconds for every env call (and for importing the target).
        build_timeout: bound in seconds for building an instance (the factory and ``make``);
            by default ``timeout``, but at least :data:`BUILD_TIMEOUT`.
        env: variables set in the child's environment (``marlspec check --faults`` passes its
            fault plan so).
    """

    def __init__(
        self,
        target: str | None = None,
        factory: Callable[[], Any] | None = None,
        *,
        timeout: float = 10.0,
        build_timeout: float | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        if (target is None) == (factory is None):
            raise ValueError("give exactly one of target and factory")
        self.target = target
        self.timeout = timeout
        self.build_timeout = max(timeout, BUILD_TIMEOUT) if build_timeout is None else build_timeout
        self._factory_file: Path | None = None
        how, what = "target", target or ""
        if factory is not None:
            try:
                pickled = pickle.dumps(factory)
            except Exception as err:
                raise LoadError(
                    f"the env factory {factory!r} cannot be sent to a child process "
                    f"({type(err).__name__}); pass a module-level function or class, or a "
                    "target string"
                ) from err
            handle, name = tempfile.mkstemp(prefix="marlspec-factory-")
            os.write(handle, pickled)
            os.close(handle)
            self._factory_file = Path(name)
            how, what = "factory", name
        self._factory = factory
        self._env = dict(env or {})
        self._child = Child(
            "marlspec.conformance.remote", [how, what], prefix="marlspec-env-", env=env
        )
        self.last_findings: list[Finding] = []
        """Findings the child sent with its last answer (also when the call failed)."""
        self.spawned = 0
        self.close_hung = False
        """Whether a ``close()`` of this host's env has hung (:meth:`closing`)."""
        self.close_failure: Finding | None = None
        """The last ``close()`` of an env instance that hung (TO-1) or raised (EXC-1), until
        :meth:`take_close_failure` takes it."""

    @property
    def output_tail(self) -> str:
        """The last lines the env printed."""
        return self._child.output_tail

    def sibling(self, env: Mapping[str, str]) -> EnvHost:
        """A host of the same target (or factory) with the same bounds, whose child gets these
        environment variables on top of this one's (another ``PYTHONHASHSEED``, say)."""
        return EnvHost(
            self.target,
            None if self.target is not None else self._factory,
            timeout=self.timeout,
            build_timeout=self.build_timeout,
            env={**self._env, **env},
        )

    def _start(self) -> None:
        """Start the child and load the target in it (bounded: the import by the timeout).

        Raises:
            LoadError: the target cannot be loaded: it raised, exited, killed the child or did
                not finish within the timeout; one line naming it and the reason.
        """
        self._child.start()
        self.spawned += 1
        name = self.target or "the env factory"
        doing = "unpickling the env factory" if self.target is None else import_label(name)
        status, payload = "", None
        for bound in (_STARTUP_TIMEOUT, self.timeout):  # our interpreter; then the target
            what = "starting the checker's child process" if status == "" else doing
            try:
                status, payload, _ = self._child.receive(bound, _reply_shape(None))
            except ChildTimeout:
                raise LoadError(f"{name}: {what} did not finish within {bound:g} s") from None
            except ChildDied as err:
                raise LoadError(f"{name}: {what} killed the child ({err.how})") from None
            if status == "error":
                self.kill()
                message = str(payload["message"])
                if payload["type"] != "LoadError":
                    message = f"{doing} raised {payload['type']}: {message}"
                raise LoadError(message if message.startswith(f"{name}:") else f"{name}: {message}")

    def _receive(self, call: str, timeout: float) -> tuple[str, Any, list[Finding]]:
        try:
            message: tuple[str, Any, list[Finding]] = self._child.receive(
                timeout, _reply_shape(call)
            )
        except ChildTimeout as err:
            raise StepTimeout(call, timeout, err.where) from None
        except ChildRefused as err:
            raise UntransferableValue(call, err.exitcode, str(err.reason)) from None
        except ChildDied as err:
            raise EnvCrashed(call, err.exitcode, self.output_tail, err.how) from None
        return message

    def request(self, kind: str, *args: Any) -> tuple[Any, list[Finding]]:
        """Send one request; return ``(result, findings)``.

        Raises:
            StepTimeout, EnvCrashed: the child was lost (it is restarted by the next make()).
            ContractViolation: the adapter in the child refused the env's return.
            RemoteError: the env raised; type, message, notes and traceback are kept.
            LoadError: the factory raised or returned something that is not an env.
        """
        if not self._child.alive:
            if kind not in _BUILDS:  # a build starts a new child; any other call needs the old
                raise EnvCrashed(
                    kind, self._child.exitcode(), "the env process is gone; build a new instance"
                )
            self._start()
        bound = self.build_timeout if kind in _BUILDS else self.timeout
        try:
            self._child.send((kind, args))
            status, payload, findings = self._receive(kind, bound)
        except ChildDied as err:
            raise EnvCrashed(kind, err.exitcode, self.output_tail, err.how) from None
        except BaseException as err:
            if not isinstance(err, Exception):  # the caller's interrupt (a signal handler's
                # exception, pytest-timeout's): this request's reply would be read as the next
                # one's, so the child goes (the next build starts another)
                self._child.kill()
            raise
        self.last_findings = findings
        if status == "ok":
            return payload, findings
        if payload["type"] == "LoadError":
            raise LoadError(payload["message"])
        if "findings" in payload:
            raise ContractViolation(payload["findings"])
        error = RemoteError(payload["type"], payload["message"], payload["traceback"])
        for note in payload.get("notes", ()):  # such as the one marking env.state()'s exceptions
            error.add_note(note)
        raise error

    def make(self) -> RemoteAdapter:
        """A fresh env instance in the child (the previous one is closed)."""
        spec, findings = self.request("make")
        return RemoteAdapter(self, spec, findings)

    def make_fresh(self) -> None:
        """Build the never reset instance :meth:`step_before_reset_raises` steps (bounded as
        building is)."""
        self.request("make_fresh")

    def step_before_reset_raises(self) -> bool:
        """Whether the instance :meth:`make_fresh` built refuses ``step`` before ``reset``
        (clause API-7; bounded as a call is); the instance is closed after (:meth:`closing`)."""
        try:
            raised, _ = self.request("step_before_reset")
        finally:
            if self._child.alive:
                self.closing("close_fresh")
        return bool(raised)

    def closing(self, kind: str) -> None:
        """Send a close request (``close`` or ``close_fresh``): a close() that hangs (TO-1) or
        raises (EXC-1) is kept as :attr:`close_failure` for the next run to report, since it
        hangs or crashes its user's program at its end. A crash in ``close()`` (``os._exit``, a
        segfault) is EXC-1 too; a child already gone (killed after a hang) has nothing to close.
        Once a ``close()`` has hung, later instances are not closed but killed with their child:
        the hang is reported once, and each further close would cost a whole timeout (a red
        team's env with one hanging ``close()`` took three timeouts to fail)."""
        if not self._child.alive:
            return
        if self.close_hung:
            self.kill()
            return
        try:
            self.request(kind)
        except StepTimeout as err:
            self.close_failure = Finding("TO-1", str(err))
            self.close_hung = True
            self.kill()
        except RemoteError as err:
            self.close_failure = Finding("EXC-1", f"env raised {err} in env.close")
        except EnvCrashed as err:
            self.close_failure = Finding("EXC-1", str(err))
        except ContractViolation:
            return

    def take_close_failure(self) -> Finding | None:
        """The finding of a ``close()`` that failed since the last call, if one did (cleared);
        its episode is unset."""
        failure, self.close_failure = self.close_failure, None
        return failure

    def kill(self) -> None:
        """Stop the child and whatever the env started, now (idempotent)."""
        self._child.kill()

    def close(self) -> None:
        """Ask the child to quit, then make sure it is gone; remove the log file."""
        self._child.close(quit_message=("quit", ()))
        if self._factory_file is not None:
            self._factory_file.unlink(missing_ok=True)

    def __enter__(self) -> EnvHost:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RemoteAdapter(AdapterBase):
    """The trainer's face of an env instance living in an :class:`EnvHost` child."""

    def __init__(self, host: EnvHost, spec: EnvSpec, findings: list[Finding]) -> None:
        self._host = host
        self._spec = spec
        self._log = FindingLog(Mode.COLLECT)
        self._pending = list(findings)
        self._closed = False

    @property
    def spec(self) -> EnvSpec:
        return self._spec

    @property
    def raw(self) -> Any:
        return self._host

    @property
    def log(self) -> FindingLog:
        """Where the child's findings about this instance go (the trainer's log, once the
        trainer has bound it)."""
        return self._log

    def observation_space(self, agent: AgentId) -> Any:
        return self._spec.observation_spaces[agent]

    def action_space(self, agent: AgentId) -> Any:
        return self._spec.action_spaces[agent]

    def _call(self, name: str, *args: Any) -> Any:
        self._host.last_findings = []
        try:
            result, _ = self._host.request(name, *args)
        finally:
            pending, self._pending = self._pending + self._host.last_findings, []
            self._log.report(pending)
        return result

    def reset(self, seed: int | None, options: Mapping[str, Any] | None) -> ResetOutcome:
        outcome: ResetOutcome = self._call(
            "reset", seed, None if options is None else dict(options)
        )
        return outcome

    def step(
        self, actions: Mapping[AgentId, Any], frozen: Mapping[AgentId, Any] | None = None
    ) -> StepOutcome:
        # the env runs in the child, whose adapter's probe copies what it hands the env
        outcome: StepOutcome = self._call("step", dict(actions))
        return outcome

    def random_generator(self) -> str:
        """Where this env instance draws its randomness from (found in the child, for DET-3):
        a generator of its own, a global one (numpy's or ``random``'s), or ``""``: none seen."""
        found: str = self._call("random_generator")
        return found

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._host.closing("close")


if __name__ == "__main__":
    _child_main(sys.argv[1:])
