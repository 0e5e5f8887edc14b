"""``python -m marlspec`` and the ``marlspec`` command: the CLI, with Ctrl-C or SIGTERM while
its modules load (before :func:`marlspec.cli.main` has its handlers) one line and exit 130 or
143, no traceback and no silent death by the signal."""

from __future__ import annotations

import signal
import sys


class Terminated(KeyboardInterrupt):
    """SIGTERM before the command's own handlers are in place (:func:`main`)."""

    signum = signal.SIGTERM


def _terminated(_signum: int, _frame: object) -> None:
    raise Terminated


def main() -> int:
    """Load the CLI and run it; return the exit code."""
    signal.signal(signal.SIGTERM, _terminated)  # the command's own handlers replace it
    try:
        from marlspec.cli import main as run
    except KeyboardInterrupt as err:
        for signum in (signal.SIGINT, signal.SIGTERM):  # exiting: a second one changes nothing
            signal.signal(signum, signal.SIG_IGN)
        if isinstance(err, Terminated):
            print("marlspec: terminated (SIGTERM)", file=sys.stderr)
            return 128 + signal.SIGTERM
        print("marlspec: interrupted", file=sys.stderr)
        return 128 + signal.SIGINT
    try:
        return run()
    except Terminated:  # where the command set no handler of its own (a usage error's exit)
        print("marlspec: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM


if __name__ == "__main__":
    sys.exit(main())
