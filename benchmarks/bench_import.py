"""What ``import marlspec`` costs a fresh interpreter, against the interpreter's own start.

Run: ``.venv/bin/python benchmarks/bench_import.py`` (part of ``make bench``, ~5 s; ``--quick``
for a smoke run). Each variant is a fresh ``python -c CODE`` process, timed from outside (the
wall time of ``subprocess.run``), the variants interleaved round by round (the order rotating),
the median of ``--runs`` per variant. Every process runs with ``-X importtime``, so besides the
wall time the report gives the time the interpreter itself records for ``import marlspec``
(the ``marlspec`` line's cumulative figure: steadier than the wall time on a loaded machine):

- ``pass``: ``python -c "pass"``, the baseline (the interpreter's start, site and the editable
  install's ``.pth`` included);
- ``import``: ``python -c "import marlspec"``: the package loads its names on first use
  (``marlspec._lazy``), so this is what a bare import costs;
- ``every name``: ``import marlspec`` and every name of ``marlspec.__all__`` resolved (numpy,
  gymnasium, the trainer, the conformance suite): what the package cost before the names were
  lazy, and what a program that uses them all still pays.

``--before SRC`` adds ``import marlspec`` from another tree's ``src`` (``PYTHONPATH=SRC``), in
the same rounds, e.g. the tree before lazy loading: ``mkdir /tmp/before && git archive
9b46827^ src | tar -x -C /tmp/before`` then ``--before /tmp/before/src``. The difference to
``pass`` is the import's own cost. Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

EVERY_NAME = "import marlspec\nfor name in marlspec.__all__: getattr(marlspec, name)"
VARIANTS = {
    "pass": "pass",
    "import": "import marlspec",
    "every name": EVERY_NAME,
}


def run_once(code: str, env: dict[str, str]) -> tuple[float, float | None]:
    """Seconds of wall time for a fresh ``python -X importtime -c code``, and the seconds its
    ``import marlspec`` took by ``-X importtime`` (``None`` when it imports no marlspec)."""
    command = [sys.executable, "-X", "importtime", "-c", code]
    started = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"bench_import: {code!r} exited {done.returncode}: {done.stderr!r}")
    for line in done.stderr.splitlines():  # "import time: self | cumulative | name"
        fields = line.split("|")
        if len(fields) == 3 and fields[2].rstrip() == " marlspec":
            return seconds, int(fields[1]) / 1e6
    return seconds, None


def origin(env: dict[str, str]) -> str:
    """The ``marlspec/__init__.py`` that ``env`` imports."""
    code = "import marlspec; print(marlspec.__file__)"
    command = [sys.executable, "-c", code]
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=False)
    return done.stdout.strip() or f"(failed: {done.stderr.strip()[-200:]})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--runs", type=int, help="processes per variant (default 11)")
    parser.add_argument("--quick", action="store_true", help="3 runs per variant")
    parser.add_argument("--before", type=Path, help="another tree's src, measured alongside")
    args = parser.parse_args(argv)
    runs = args.runs or (3 if args.quick else 11)
    here = dict(os.environ)
    variants: dict[str, tuple[str, dict[str, str]]] = {
        name: (code, here) for name, code in VARIANTS.items()
    }
    if args.before is not None:
        before = {**here, "PYTHONPATH": str(args.before.resolve())}
        variants["import (--before)"] = ("import marlspec", before)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"fresh interpreters, {runs} interleaved rounds, median per variant; Python "
        f"{platform.python_version()} on {platform.machine()}, {os.cpu_count()} cores, "
        f"load average {load:.2f} at the start"
    )
    print(f"marlspec from {origin(here)}")
    if args.before is not None:
        print(f"--before: marlspec from {origin(before)}")
    names = list(variants)
    for name in names:  # warm-up: the page cache, the .pyc files
        run_once(*variants[name])
    seconds: dict[str, list[float]] = {name: [] for name in names}
    recorded: dict[str, list[float]] = {name: [] for name in names}
    for i in range(runs):
        shift = i % len(names)
        for name in names[shift:] + names[:shift]:
            wall, inner = run_once(*variants[name])
            seconds[name].append(wall)
            if inner is not None:
                recorded[name].append(inner)
    base = statistics.median(seconds["pass"])
    head = f"{'variant':<20} {'wall ms':>8} {'min..max ms':>14} {'over pass':>10}"
    print(f"{head} {'import marlspec (-X importtime) ms':>35}")
    for name in names:
        values = [s * 1e3 for s in seconds[name]]
        median = statistics.median(values)
        spread = f"{min(values):.1f}..{max(values):.1f}"
        inner = recorded[name]
        own = f"{statistics.median(inner) * 1e3:.1f}" if inner else "-"
        print(f"{name:<20} {median:>8.1f} {spread:>14} {median - base * 1e3:>+10.1f} {own:>35}")
    for name, what in (("import", "import marlspec"), ("import (--before)", "--before")):
        if name in names:
            over = (statistics.median(seconds[name]) - base) * 1e3
            own = statistics.median(recorded[name]) * 1e3
            print(
                f"{what}: {own:.1f} ms by -X importtime, {over:.1f} ms of wall time over "
                f"the interpreter's start ({base * 1e3:.1f} ms)"
            )
    every = (statistics.median(seconds["every name"]) - base) * 1e3
    print(f"every public name resolved: {every:.1f} ms of wall time over the interpreter's start")
    return 0


if __name__ == "__main__":
    sys.exit(main())
