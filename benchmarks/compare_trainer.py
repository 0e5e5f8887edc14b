"""The trainer benchmark on two source trees, interleaved: before/after figures from one run.

Run: ``.venv/bin/python benchmarks/compare_trainer.py BEFORE_SRC AFTER_SRC [--rounds N]``, for
example with ``git archive main src | tar -x -C /tmp/before`` as ``/tmp/before/src``. Each round
runs ``bench_trainer.py --seconds S`` once per tree (the order alternating), in a fresh
interpreter with ``PYTHONPATH`` set to that tree; every run reports its own median ratios to its
own bare loop, and this script prints, per tree and variant, the median of those ratios over the
rounds (with min..max). The benchmark file itself is this checkout's, so both trees run the same
variants (a tree without ``Needs`` runs the declaring agent undeclared: its full record).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

BENCH = Path(__file__).resolve().parent / "bench_trainer.py"
VARIANTS = ("lean", "off", "strict")


def one_run(src: str, seconds: float) -> dict[str, float]:
    """Ratios to the bare loop of one ``bench_trainer.py`` run against ``src``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "medians.json"
        env = {**os.environ, "PYTHONPATH": src}
        subprocess.run(
            [sys.executable, str(BENCH), "--seconds", str(seconds), "--json", str(out)],
            env=env,
            check=True,
            stdout=subprocess.DEVNULL,
        )
        median = json.loads(out.read_text())["median"]
    return {name: median[name] / median["bare"] for name in VARIANTS} | {
        "bare_us": median["bare"] * 1e6
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("before", help="the src/ folder of the 'before' tree")
    parser.add_argument("after", help="the src/ folder of the 'after' tree")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--seconds", type=float, default=6.0, help="per bench_trainer run")
    args = parser.parse_args(argv)
    trees = {"before": args.before, "after": args.after}
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for index in range(args.rounds):
        order = list(trees) if index % 2 == 0 else list(reversed(trees))
        for name in order:
            runs[name].append(one_run(trees[name], args.seconds))
            print(f"round {index + 1} {name}: {runs[name][-1]}", file=sys.stderr)
    print(f"{args.rounds} interleaved rounds of {args.seconds:g} s per tree; ratio to bare loop")
    print(f"{'tree':<8} {'variant':<8} {'median':>7}   min..max     bare µs/step (median)")
    for name, results in runs.items():
        bare = statistics.median(r["bare_us"] for r in results)
        for variant in VARIANTS:
            values = [r[variant] for r in results]
            print(
                f"{name:<8} {variant:<8} {statistics.median(values):>6.2f}x   "
                f"{min(values):.2f}..{max(values):.2f}   {bare:.1f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
