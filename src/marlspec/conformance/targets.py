"""Resolve a target named on the command line into the object it names.

Forms (fixed by DESIGN.md): ``package.module:attr``, ``path/to/file.py:attr`` (``attr`` may be
dotted), or a bare module name such as ``pettingzoo.butterfly.pistonball_v6`` (for an env: its
``parallel_env``, else ``env``). Every failure is a :class:`~marlspec.errors.LoadError` with one
line naming the target and the reason.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

from marlspec.errors import ContractViolation, LoadError

__all__ = ["EnvFactoryFailed", "adapted_env", "env_factory", "load_target", "refuse_adapter"]

_ENV_ATTRS = ("parallel_env", "env")
_FILE_MODULE_PREFIX = "_marlspec_target_"
_T = TypeVar("_T")


def _import_file(path: Path, target: str) -> ModuleType:
    if not path.is_file():
        raise LoadError(f"{target}: no such file {str(path)!r}")
    # the same name in every process (hash() of a str is not: it follows PYTHONHASHSEED, and
    # the name is in every pickle of the file's classes, which the DET checks compare)
    digest = hashlib.sha256(str(path.resolve()).encode("utf-8", "surrogateescape")).hexdigest()
    name = f"{_FILE_MODULE_PREFIX}{digest[:16]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise LoadError(f"{target}: cannot import {str(path)!r} as a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    sys.path.insert(0, str(path.resolve().parent))  # so the file's sibling imports work
    try:
        spec.loader.exec_module(module)
    except Exception as err:
        del sys.modules[name]
        raise LoadError(
            f"{target}: importing {str(path)!r} raised {type(err).__name__}: {err}"
        ) from err
    except SystemExit as err:
        del sys.modules[name]
        raise LoadError(f"{target}: importing {str(path)!r} called sys.exit({err.code!r})") from err
    return module


def _import_module(name: str, target: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        raise LoadError(f"{target}: module {err.name or name!r} not found") from err
    except Exception as err:
        raise LoadError(f"{target}: importing {name!r} raised {type(err).__name__}: {err}") from err
    except SystemExit as err:
        raise LoadError(f"{target}: importing {name!r} called sys.exit({err.code!r})") from err


def import_label(target: str) -> str:
    """``importing 'x.py'`` or ``importing 'pkg.mod'``: what loading ``target`` does first."""
    location = target.rpartition(":")[0] if ":" in target else target
    return f"importing {location!r}"


def _split(target: str) -> tuple[ModuleType, str | None]:
    if not target or not target.strip():
        raise LoadError("empty target: expected module:attr, file.py:attr or a module name")
    location, sep, attr = target.rpartition(":") if ":" in target else (target, "", "")
    if sep and not attr:
        raise LoadError(f"{target}: nothing after ':' (expected an attribute name)")
    if location.endswith(".py") or "/" in location or "\\" in location:
        return _import_file(Path(location), target), attr or None
    return _import_module(location, target), attr or None


def load_target(target: str) -> Any:
    """The object ``target`` names (``module:attr`` or ``file.py:attr``).

    Raises:
        LoadError: not importable, or no such attribute.
    """
    module, attr = _split(target)
    if attr is None:
        return module
    obj: Any = module
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            where = module.__name__
            if where.startswith(_FILE_MODULE_PREFIX):  # name the file, not our internal name
                where = repr(getattr(module, "__file__", None) or target.rpartition(":")[0])
            raise LoadError(f"{target}: {where} has no attribute {attr!r}") from None
    return obj


def env_factory(target: str) -> Callable[[], Any]:
    """A zero-argument factory for the env ``target`` names.

    A bare module name uses the module's ``parallel_env``, else its ``env``. The attribute must
    be callable (a class or a zero-argument factory).

    Raises:
        LoadError: with one line naming the target and the reason.
    """
    obj = load_target(target)
    if isinstance(obj, ModuleType):
        for name in _ENV_ATTRS:
            candidate = getattr(obj, name, None)
            if callable(candidate):
                obj = candidate
                break
        else:
            raise LoadError(f"{target}: the module has neither parallel_env nor env")
    if not callable(obj):
        raise LoadError(
            f"{target}: {type(obj).__name__} is not callable (expected an env class or a "
            "zero-argument factory)"
        )
    return obj  # type: ignore[no-any-return]


def refuse_adapter(env: Any) -> Any:
    """``env``, which an env factory returned, unless it is a marlspec adapter: one the factory
    wrapped itself would be used as it is, without the check's probe and with whatever checks it
    was built with (``adapt(env, log, checks=False)``, a subclass of its own): certified
    unchecked (``marlspec check``), or the agent checked against an env whose own checks are off
    (``marlspec check-agent``).

    Raises:
        LoadError: ``env`` is an adapter.
    """
    from marlspec.envs.base import AdapterBase

    if isinstance(env, AdapterBase):
        raise LoadError(
            f"the env factory returned a marlspec adapter ({type(env).__name__}), not an env: "
            "return the PettingZoo or Gymnasium env itself (marlspec adapts it)"
        )
    return env


class EnvFactoryFailed(LoadError):
    """The env factory of an agent check could not build an env (:func:`adapted_env`): the
    env's failure, never the agent's."""


def adapted_env(make_env: Callable[[], Any], target: str) -> Any:
    """The adapter over a new env from ``make_env``, the factory ``target`` names (the agent
    checks' env: its findings collected, not raised).

    Raises:
        EnvFactoryFailed: one line naming ``target``: the factory raised, returned a marlspec
            adapter or no env. The agent is not blamed for an env that cannot be built.
    """
    from marlspec.checks.findings import FindingLog, Mode
    from marlspec.envs import adapt

    try:
        env = make_env()
    except Exception as err:
        raise EnvFactoryFailed(
            f"{target}: the env factory raised {type(err).__name__}: {one_line(str(err))}"
        ) from err
    try:
        return adapt(refuse_adapter(env), FindingLog(Mode.COLLECT))
    except (LoadError, ContractViolation) as err:  # not an env, or one with no agents
        raise EnvFactoryFailed(f"{target}: {one_line(str(err))}") from err


def load_in_child(target: str, resolve: Callable[[str], _T]) -> _T:
    """``resolve(target)`` in a supervised child, where whatever the target raises is its own.

    No interrupt can come from the user in the child, so a ``KeyboardInterrupt`` (or any other
    ``BaseException``) raised while the target is imported is a load error like any other.

    Raises:
        LoadError: with one line naming the target and the reason.
    """
    try:
        return resolve(target)
    except LoadError:
        raise
    except BaseException as err:  # in the child: the target's, whatever it is
        raise LoadError(
            f"{target}: {import_label(target)} raised {type(err).__name__}: {err}"
        ) from err


def agent_from(obj: Any, target: str, spec: Any, *, instance: bool = True) -> Any:
    """The agent ``obj`` (what ``target`` names) stands for: one rule for every command.

    A class or another callable without ``get_action`` is a factory: it is called with the
    env's ``EnvSpec`` when it takes one argument, else with none (``spec`` is ``None`` when
    there is no spec to give: then only with none). An object with a callable ``get_action``
    is the agent itself (refused when ``instance`` is false: the caller needs fresh agents).

    Raises:
        LoadError: the factory raised (anything: this runs in a supervised child), needs other
            arguments, or gave no object with ``get_action(request)``.
    """
    acts = callable(getattr(obj, "get_action", None))
    if isinstance(obj, type) or (callable(obj) and not acts):
        args = _factory_args(obj, spec)
        if args is None:
            raise LoadError(
                f"{target}: the agent factory takes arguments it cannot be given (expected no "
                "argument" + ("" if spec is None else " or the env's EnvSpec") + ")"
            )
        try:
            agent = obj(*args)
        except BaseException as err:  # in the child: the factory's, whatever it is
            raise LoadError(
                f"{target}: the agent factory raised {type(err).__name__}: {err}"
            ) from err
        if not callable(getattr(agent, "get_action", None)):
            raise LoadError(
                f"{target}: the factory returned {type(agent).__name__}, which has no "
                "get_action(request) method"
            )
        return agent
    if not acts:
        raise LoadError(
            f"{target}: {type(obj).__name__} is not callable and has no get_action(request) "
            "method (expected an agent class, an agent factory or an agent)"
        )
    if not instance:
        raise LoadError(
            f"{target}: {type(obj).__name__} is an agent instance; name its class or a factory "
            "instead (the check builds fresh agents)"
        )
    return obj


def _factory_args(factory: Any, spec: Any) -> tuple[Any, ...] | None:
    """``(spec,)`` when ``factory`` takes one argument, ``()`` when none, ``None`` otherwise."""
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):  # no signature (a builtin): give it the spec if any
        return () if spec is None else (spec,)
    candidates: list[tuple[Any, ...]] = [] if spec is None else [(spec,)]
    for args in [*candidates, ()]:
        try:
            signature.bind(*args)
        except TypeError:
            continue
        return args
    return None


def one_line(text: str) -> str:
    """``text`` on one line (a load error's message is printed as one line)."""
    return " / ".join(line.strip() for line in text.strip().splitlines() if line.strip())


def factory_name(factory: Callable[[], Any]) -> str:
    """``module:qualname`` for a factory a target string can name again, else its name."""
    module = getattr(factory, "__module__", None)
    qualname = getattr(factory, "__qualname__", None)
    if not isinstance(qualname, str):
        return repr(factory)
    if module and module != "__main__" and "<" not in qualname:
        return f"{module}:{qualname}"
    return qualname
