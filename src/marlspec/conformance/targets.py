"""Resolve a target named on the command line into the object it names.

Forms (fixed by DESIGN.md): ``package.module:attr``, ``path/to/file.py:attr`` (``attr`` may be
dotted), or a bare module name such as ``pettingzoo.butterfly.pistonball_v6`` (for an env: its
``parallel_env``, else ``env``). Every failure is a :class:`~marlspec.errors.LoadError` with one
line naming the target and the reason.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

from marlspec.errors import LoadError

__all__ = ["env_factory", "load_target"]

_ENV_ATTRS = ("parallel_env", "env")
_FILE_MODULE_PREFIX = "_marlspec_target_"


def _import_file(path: Path, target: str) -> ModuleType:
    if not path.is_file():
        raise LoadError(f"{target}: no such file {str(path)!r}")
    name = f"{_FILE_MODULE_PREFIX}{abs(hash(str(path.resolve())))}"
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
    return module


def _import_module(name: str, target: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as err:
        raise LoadError(f"{target}: module {err.name or name!r} not found") from err
    except Exception as err:
        raise LoadError(f"{target}: importing {name!r} raised {type(err).__name__}: {err}") from err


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


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """What is printed meanwhile goes to stderr, also at the file-descriptor level.

    The target is imported in this process too (to fail fast with one line); a module that
    prints a banner when imported (pygame does) must not corrupt ``--json -`` on stdout.
    """
    sys.stdout.flush()
    saved: int | None = None
    with contextlib.suppress(OSError):  # no usable fd 1 or 2: Python-level redirection only
        saved = os.dup(1)
        os.dup2(2, 1)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.flush()
        if saved is not None:
            os.dup2(saved, 1)
            os.close(saved)


def load_quietly(target: str) -> None:
    """Resolve ``target`` here (raising LoadError with one line) without printing to stdout."""
    with stdout_to_stderr():
        env_factory(target)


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
