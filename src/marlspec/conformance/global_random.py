"""Whether an env draws from a global random generator: numpy's (``np.random``) or ``random``'s.

DET-3 warns of an env whose episodes the seed does not change only when the env has randomness
for a seed to drive; :func:`~marlspec.checks.determinism.holds_random_generator` looks for a
generator the env holds. An env that draws from numpy's global generator (``np.random.uniform``)
holds none: one that re-seeded it with a constant in every reset passed with DET-3 "not
exercised". The env's child keeps a :class:`GlobalDraws`, which reads the state of both global
generators before and after every reset (what a step drew shows at the next reset, or when DET-3
asks): a state that changed into one that is not freshly seeded is a draw. Seeding alone
(``np.random.seed(seed)`` in an env with nothing random in it) is none.

Reading numpy's state costs about 70 µs, ``random``'s 15: twice a reset, never a step, and no
more once a draw was seen.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np

__all__ = ["NUMPY", "OWN", "PYTHON", "GlobalDraws"]

OWN = "a random generator of its own"
NUMPY = "numpy's global random generator (np.random)"
PYTHON = "the random module's global generator"

_FRESH = 624
"""Where a Mersenne Twister's position is once seeded (both generators are one): its words."""


def _numpy_state() -> tuple[Any, ...] | None:
    """``('MT19937', key, pos, has_gauss, gauss)``; ``None`` when the global generator is no
    Mersenne Twister (``np.random.set_bit_generator``) or its state cannot be read."""
    try:
        state = np.random.get_state(legacy=True)
    except Exception:  # another bit generator, or a numpy without legacy states: not watched
        return None
    return state if isinstance(state, tuple) and len(state) == 5 else None


def _numpy_drew(before: tuple[Any, ...] | None, now: tuple[Any, ...] | None) -> bool:
    if before is None or now is None:
        return False
    if before[2:] == now[2:] and np.array_equal(before[1], now[1]):
        return False
    return not (now[2] == _FRESH and not now[3])  # changed, and not just seeded


def _python_drew(before: tuple[Any, ...], now: tuple[Any, ...]) -> bool:
    if before == now:
        return False
    return not (now[1][-1] == _FRESH and now[2] is None)  # changed, and not just seeded


class GlobalDraws:
    """Whether the code run since it was made drew from a global random generator.

    Attributes:
        drawn: :data:`NUMPY` or :data:`PYTHON` once a draw from that one was seen, else ``""``.
    """

    def __init__(self) -> None:
        self.drawn = ""
        self._numpy = _numpy_state()
        self._python = random.getstate()

    def look(self) -> str:
        """Compare both generators with their states at the last look; :attr:`drawn`."""
        if self.drawn:
            return self.drawn
        numpy_now, python_now = _numpy_state(), random.getstate()
        if _numpy_drew(self._numpy, numpy_now):
            self.drawn = NUMPY
        elif _python_drew(self._python, python_now):
            self.drawn = PYTHON
        self._numpy, self._python = numpy_now, python_now
        return self.drawn
