"""A correct env that talks: it prints to stdout (and writes to file descriptors 1 and 2) when
imported, built, reset and stepped. ``marlspec check --json -`` must still write only the JSON
report to stdout.
"""

from __future__ import annotations

import os
import sys

from reference import ReferenceEnv

print("chatty: imported (a banner, like pygame's)")
os.write(1, b"chatty: raw bytes on fd 1 at import\n")


class ChattyEnv(ReferenceEnv):
    """Correct in every clause; noisy on stdout and stderr."""

    def __init__(self) -> None:
        print("chatty: building")
        super().__init__()

    def reset(self, seed=None, options=None):
        print(f"chatty: reset(seed={seed})")
        os.write(1, b"{not json\n")
        print("chatty: on stderr", file=sys.stderr)
        return super().reset(seed, options)

    def step(self, actions):
        print(f"chatty: step {self.t}", flush=True)
        return super().step(actions)
