"""``marlspec check`` leaves nothing in the directory it runs in.

Hypothesis, which drives the checks' searches, keeps a cache of each module's constants in
``./.hypothesis``; run in a user's project, the check left that directory behind. The CLI now
points Hypothesis at the user's cache (``$XDG_CACHE_HOME/marlspec/hypothesis``) unless
``HYPOTHESIS_STORAGE_DIRECTORY`` says where.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "conformance" / "envs" / "reference.py"


def test_check_leaves_the_working_directory_as_it_found_it(tmp_path: Path) -> None:
    project, cache = tmp_path / "project", tmp_path / "cache"
    project.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "HYPOTHESIS_STORAGE_DIRECTORY"}
    done = subprocess.run(
        [sys.executable, "-m", "marlspec", "check", f"{REFERENCE}:ReferenceEnv", "--json", "-"],
        cwd=project,
        env={**env, "XDG_CACHE_HOME": str(cache), "NO_COLOR": "1"},
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert list(project.iterdir()) == []
    assert (cache / "marlspec" / "hypothesis").is_dir()  # where it went instead
