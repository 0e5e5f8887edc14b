"""Reference agents.

QMIX lives in :mod:`marlspec.agents.qmix` (the ``torch`` extra); it is not imported here, so
``import marlspec`` and ``import marlspec.agents`` need no torch.
"""

from __future__ import annotations

from .random import RandomAgent, random_agent

__all__ = ["RandomAgent", "random_agent"]
