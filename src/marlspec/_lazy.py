"""Packages whose public names load on first use (PEP 562), so a CLI start pays only for what
its command runs.

A package lists its public names as imports under ``if TYPE_CHECKING:`` (what type checkers
and readers see) and defines ``__getattr__`` through :func:`resolve`, which finds the module of
a name in that same import block, imports it and keeps the value in the package. One list of
names, no second table to keep in step with it.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import sys
from functools import cache
from pathlib import Path
from typing import Any

__all__ = ["names", "resolve"]


@cache
def _table(package: str) -> dict[str, str]:
    """``{name: relative module}`` from the package's ``if TYPE_CHECKING:`` imports."""
    module = sys.modules[package]
    tree = ast.parse(Path(str(module.__file__)).read_text(encoding="utf-8"))
    table: dict[str, str] = {}
    for node in tree.body:
        if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING":
            for statement in node.body:
                if isinstance(statement, ast.ImportFrom) and statement.level == 1:
                    for alias in statement.names:
                        table[alias.asname or alias.name] = f".{statement.module or ''}"
    return table


def resolve(package: str, name: str, *, submodules: bool = False) -> Any:
    """The value of ``package.name``, imported now and kept in the package. With
    ``submodules``, a name that is none of the package's public names but one of its modules
    (``marlspec.envs`` after a bare ``import marlspec``) is that module, imported now.

    Raises:
        AttributeError: the package has no such public name (or module).
    """
    where = _table(package).get(name)
    if where is None:
        if submodules and not name.startswith("__") and _is_module(package, name):
            return importlib.import_module(f".{name}", package)  # import sets the attribute
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(where, package), name)
    setattr(sys.modules[package], name, value)
    return value


def _is_module(package: str, name: str) -> bool:
    """Whether ``package`` has a module or subpackage ``name`` (found, not imported)."""
    try:
        return importlib.util.find_spec(f"{package}.{name}") is not None
    except (ImportError, ValueError):
        return False


def names(package: str) -> list[str]:
    """What ``dir(package)`` lists: what is loaded and what can be."""
    return sorted(set(vars(sys.modules[package])) | set(_table(package)))
