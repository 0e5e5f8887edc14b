"""``python -m marlspec`` and the ``marlspec`` command: the CLI, with Ctrl-C while its modules
load (before :func:`marlspec.cli.main` has its handler) one line and exit 130, no traceback."""

from __future__ import annotations

import sys


def main() -> int:
    """Load the CLI and run it; return the exit code."""
    try:
        from marlspec.cli import main as run
    except KeyboardInterrupt:
        print("marlspec: interrupted", file=sys.stderr)
        return 130
    return run()


if __name__ == "__main__":
    sys.exit(main())
