"""The optional dependency of this package, imported only when a bag is touched."""

from __future__ import annotations

import importlib
from types import ModuleType

from .errors import ReplayError

__all__ = ["require_rosbags"]

INSTALL_HINT = "rosbags is not installed: install marlspec[bag] (pip install 'marlspec[bag]')"


def require_rosbags() -> ModuleType:
    """The ``rosbags`` package.

    Raises:
        ReplayError: with one line saying how to install it, when it is missing.
    """
    try:
        return importlib.import_module("rosbags")
    except ImportError as err:
        raise ReplayError(INSTALL_HINT) from err
