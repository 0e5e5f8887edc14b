"""``marlspec replay --agent``: the replay, agent included, in a supervised child process.

``python -m marlspec.replay.child FD LOG BAG MAPPING AGENT DUMP TYPES PREFER`` (started through
:class:`~marlspec.conformance.child.Child`; ``MAPPING`` is empty for a marlspec recording,
``DUMP`` empty for no ``--dump``; ``TYPES`` the ``--types`` paths joined by
``os.pathsep``, ``PREFER`` ``1`` for ``--prefer-typestore``)
loads the agent target here, never in the checker's process, telling the parent before the
import (``("load", target)``, so it bounds the import and the agent factory by ``--timeout``)
and after (``("loaded",)``); then it replays the bag and sends back ``("result",
ReplayResult)``, or ``("load-error", line)``, ``("replay-error", line)`` or ``("internal",
line)``. What the agent
prints goes to the child's log.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from marlspec.conformance.child import attach
from marlspec.conformance.targets import agent_from, load_in_child, load_target
from marlspec.errors import LoadError

from .dump import TransitionDump
from .errors import ReplayError
from .mapping import mapping_code
from .run import replay_bag
from .typedefs import TypeChoice

__all__: list[str] = []


def _child_main(argv: list[str]) -> None:
    conn, (bag, mapping, agent_target, dump, files, prefer) = attach(argv)
    types = TypeChoice(tuple(Path(p) for p in files.split(os.pathsep) if p), prefer == "1")
    agent = None
    try:
        for target in mapping_code(mapping or None):  # imported here, each bounded as a load
            conn.send(("load", target))
            load_in_child(target, load_target)
        if agent_target:
            conn.send(("load", agent_target))
            agent = agent_from(load_in_child(agent_target, load_target), agent_target, None)
    except LoadError as err:
        conn.send(("load-error", str(err)))
        return
    except ReplayError as err:
        conn.send(("replay-error", str(err)))
        return
    conn.send(("loaded",))
    try:
        callbacks = () if not dump else (TransitionDump(Path(dump)),)
        result = replay_bag(
            bag, mapping or None, agent=agent, callbacks=callbacks, interrupts=True, types=types
        )
    except ReplayError as err:
        conn.send(("replay-error", str(err)))
        return
    except Exception as err:  # marlspec's own failure (the trainer catches the agent's)
        conn.send(("internal", f"{type(err).__name__}: {err}"))
        return
    error = callbacks[0].error if callbacks else None
    conn.send(("dump-error", error) if error is not None else ("result", result))


if __name__ == "__main__":
    _child_main(sys.argv[1:])
