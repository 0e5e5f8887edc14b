"""The parent's side of a child that loads user targets: each import bounded, one line if not.

A child that imports user code (the agent child, the replay child) sends ``("load", target)``
before importing ``target`` and ``("loaded",)`` when every target is resolved.
:func:`receive_loaded` waits for the child's next other message, bounding each import by the
call timeout, and turns a hang or crash during an import into a
:class:`~marlspec.errors.LoadError` naming the target.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from marlspec.errors import LoadError

from .child import Child, ChildDied, ChildTimeout
from .targets import import_label

__all__ = ["receive_loaded"]


def receive_loaded(
    child: Child,
    bound: float,
    timeout: float,
    *,
    then: float | None = None,
    shape: Callable[[Any], str | None] | None = None,
) -> Any:
    """The child's next message other than its load reports, waiting at most ``bound``
    (``then``, once the child said ``loaded``, when given). ``shape`` checks each other message
    (:meth:`Child.receive`); a load report must be ``("load", str)`` or ``("loaded",)``.

    Between ``("load", target)`` and the next report the child imports ``target``: then the
    wait is bounded by ``timeout``, and a hang or a crash is a load error naming the target.

    Raises:
        LoadError: a target being imported killed the child or did not finish in time.
        ChildTimeout, ChildDied: the child hung or died otherwise.
    """
    importing: str | None = None
    while True:
        wait = bound if importing is None else timeout
        try:
            message = child.receive(wait, lambda m: _load_report_shape(m, shape))
        except (ChildTimeout, ChildDied) as err:
            if importing is None:
                raise
            doing = import_label(importing)
            if isinstance(err, ChildTimeout):
                raise LoadError(f"{importing}: {doing} did not finish within {wait:g} s") from None
            raise LoadError(f"{importing}: {doing} killed the child ({err.how})") from None
        if message[0] == "load":
            importing = message[1]
        elif message[0] == "loaded":
            importing, bound = None, bound if then is None else then
        else:
            return message


def _load_report_shape(
    message: tuple[Any, ...], shape: Callable[[Any], str | None] | None
) -> str | None:
    if message[0] == "load":
        return None if len(message) == 2 and type(message[1]) is str else "a malformed load report"
    if message[0] == "loaded":
        return None if len(message) == 1 else "a malformed load report"
    return None if shape is None else shape(message)
