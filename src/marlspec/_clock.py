"""The clock marlspec keeps its bounds on, which the code it runs cannot stop: the check's (both
sides of it) and the ROS connector's (its commit, connect, reset and service bounds); and
:func:`readable`, the wait on descriptors both keep theirs with.

A check runs user code, and user code may replace the clocks of the :mod:`time` module: an agent
that makes ``time.perf_counter`` read 0.0 (AG-3 would time it at nothing), or a test of the
user's own that runs the check under freezegun or with ``time.monotonic`` patched (the checking
process's deadlines would never come, and a hung env would hang the gate). :class:`Clock` is
what both sides of a check read instead:

* ``now`` reads ``CLOCK_MONOTONIC`` through ``time.clock_gettime``, which neither freezegun nor a
  patch of ``time.monotonic``, ``time.perf_counter`` or ``time.time`` replaces, so it does not
  matter whether this module was imported while time was frozen (the pytest plugin imports the
  check inside the user's test). It is the clock ``time.monotonic`` and ``time.perf_counter``
  read on Linux.
* ``sleep`` is ``time.sleep`` as it was when this module was imported: the children import it
  before any user code, and freezegun leaves ``time.sleep`` alone.

Both live on a class, not as module attributes: freezegun's scan of ``sys.modules``, which
rebinds every module attribute that is one of the real clocks, does not reach them. Code that
waits without a clock (:func:`readable`, a lock's ``acquire(timeout=...)``) needs none.
"""

from __future__ import annotations

import functools
import select
import time
from collections.abc import Sequence

__all__ = ["Clock", "readable"]


class Clock:
    """The check's clock (see the module's docstring)."""

    __slots__ = ()
    now = staticmethod(functools.partial(time.clock_gettime, time.CLOCK_MONOTONIC))
    """Seconds, for intervals and deadlines only (``CLOCK_MONOTONIC``)."""
    sleep = staticmethod(time.sleep)
    """``time.sleep`` as it was when marlspec loaded (AG-6's two looks 50 ms apart: an agent
    that makes ``time.sleep`` a no-op would make them back to back)."""


def readable(fds: Sequence[int], timeout: float | None) -> set[int]:
    """Those of ``fds`` that are readable or closed within ``timeout`` s (``None``: no bound).

    ``poll``, not ``select``: the kernel keeps the bound (no clock a test can stop), and no
    descriptor number is too high for it (``select`` raises ``ValueError`` past 1023, where the
    descriptors of a checking process with many files open, a long test session's, land).
    """
    poller = select.poll()
    for fd in fds:
        poller.register(fd, select.POLLIN)
    wait_ms = None if timeout is None else max(0.0, timeout) * 1e3
    return {fd for fd, _events in poller.poll(wait_ms)}
