"""``marlspec(*args)``: the real CLI in a fresh interpreter, as a user runs it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def marlspec(
    *args: str, cwd: Path | None = None, timeout: float = 120, no_color: bool = False
) -> subprocess.CompletedProcess[str]:
    """Run ``python -m marlspec ARGS`` (output captured as text, no check of the exit code)."""
    return subprocess.run(
        [sys.executable, "-m", "marlspec", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        check=False,
        timeout=timeout,
        env={**os.environ, "NO_COLOR": "1"} if no_color else None,
    )


def python(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run ``python ARGS`` (a script, or ``-m pytest ...``) in a fresh interpreter, as a user's
    own program runs (output captured as text, no check of the exit code)."""
    return subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        check=False,
        timeout=timeout,
    )
