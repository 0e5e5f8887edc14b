"""``marlspec check`` on every PettingZoo env of the butterfly, classic and sisl families.

The slow, complete sweep behind ``tests/test_check_pettingzoo.py`` (which runs a smaller
profile and leaves the slowest envs to this script). Each env is checked through the real CLI,
``python -m marlspec check MODULE --profile PROFILE --json FILE``, one child process per env.
The script prints a progress line on stderr as each env is done, then one table row per env:
its verdict, the MUST clauses it fails, the SHOULD warnings, what the run did not exercise, and
the wall time. An env whose extra is not installed is listed as ``not installed`` with the
import error.

Known genuine findings (confirmed by hand, see ``docs/findings.md``) are in ``KNOWN_FINDINGS``,
keyed by env family (the module name without ``_vN``); the script exits 1 when a verdict differs
from the family's (a correct env must pass, an env with a known bug must fail with exactly its
clause), printing what changed, and 0 otherwise.

Run (with ``--jobs 2`` on 2 busy cores, about 10 minutes; pistonball alone takes 2.5 minutes):

    .venv/bin/python scripts/check_pettingzoo.py
    .venv/bin/python scripts/check_pettingzoo.py --jobs 2 classic    # one family, two at a time
    .venv/bin/python scripts/check_pettingzoo.py --profile full rps_v2 tictactoe_v3
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
FAMILIES = ("butterfly", "classic", "sisl")
_ENV_MODULE = re.compile(r"^[a-z_]+_v\d+$")


@dataclass(frozen=True)
class Known:
    """A genuine bug of an env family, confirmed by hand (``docs/findings.md``).

    Attributes:
        clause: the one MUST clause the family's envs fail.
        confirmed: the env versions and PettingZoo releases it was confirmed on by hand.
    """

    clause: str
    confirmed: str


KNOWN_FINDINGS: dict[str, Known] = {
    "butterfly.knights_archers_zombies": Known("DET-2", "v11 on PettingZoo 1.27.0 and 1.28.0"),
    "sisl.multiwalker": Known("EXC-1", "v9 on PettingZoo 1.27.0, v10 on 1.28.0"),
}
"""Env *families* (the module name without its ``_vN``) with a genuine bug, and its clause.

Keyed by family, not module, so that an upstream release that bumps an env's version (1.28.0
moved multiwalker to v10, go and pursuit to v6) keeps the verdict; a new version that no longer
fails, or fails differently, is reported by :func:`unexpected` with what changed.
"""

MARLSPEC_BUGS: dict[str, str] = {}
"""Correct env families marlspec cannot check yet: their row is wrong until marlspec is fixed."""


def family(module: str) -> str:
    """``pettingzoo.sisl.multiwalker_v10`` -> ``sisl.multiwalker``."""
    return re.sub(r"_v\d+$", "", module.removeprefix("pettingzoo."))


def env_version(module: str) -> str:
    """``pettingzoo.sisl.multiwalker_v10`` -> ``v10``."""
    match = re.search(r"_(v\d+)$", module)
    return match.group(1) if match else "?"


def pettingzoo_envs(families: tuple[str, ...] = FAMILIES) -> list[str]:
    """Module names of every versioned env module of ``families`` (no env is imported)."""
    found = []
    for family in families:
        package = importlib.import_module(f"pettingzoo.{family}")
        for info in pkgutil.iter_modules(package.__path__):
            if not info.ispkg and _ENV_MODULE.match(info.name):
                found.append(f"pettingzoo.{family}.{info.name}")
    return sorted(found)


def missing_dependency(module: str) -> str | None:
    """Why ``module``'s env cannot be built here (an import error), or ``None`` if it can."""
    from gymnasium.error import DependencyNotInstalled

    try:
        env_module = importlib.import_module(module)
        factory: Callable[[], Any] = getattr(env_module, "parallel_env", None) or env_module.env
        factory().close()
    except (ImportError, DependencyNotInstalled) as err:
        return f"{type(err).__name__}: {err}"
    return None


def expected_clause(module: str) -> str | None:
    """The clause ``module``'s family is known to fail (``None``: it must pass)."""
    known = KNOWN_FINDINGS.get(family(module))
    return known.clause if known else None


def unexpected(module: str, verdict: str, failed: list[str]) -> str | None:
    """``None`` when ``module`` got its family's verdict, else one line saying what changed."""
    got = f"{verdict} {','.join(failed)}".strip() if failed else verdict
    known = KNOWN_FINDINGS.get(family(module))
    if known is None:
        if verdict == "pass" and not failed:
            return None
        return (
            f"{module}: expected pass (family {family(module)} has no known finding), got {got}: "
            "confirm the finding by hand, then add it to KNOWN_FINDINGS and docs/findings.md"
        )
    if verdict == "fail" and failed == [known.clause]:
        return None
    change = (
        f"no longer fails {known.clause}: PettingZoo may have fixed the bug"
        if known.clause not in failed
        else f"fails {','.join(c for c in failed if c != known.clause)} besides {known.clause}"
    )
    return (
        f"{module}: expected fail {known.clause} (family {family(module)}, confirmed by hand on "
        f"{known.confirmed}), got {got}; {env_version(module)} {change}: re-check by hand "
        "(docs/findings.md), then update KNOWN_FINDINGS"
    )


@dataclass
class Row:
    module: str
    verdict: str = "-"
    failed: list[str] = field(default_factory=list)
    warned: list[str] = field(default_factory=list)
    unexercised: list[str] = field(default_factory=list)
    seconds: float = 0.0
    note: str = ""

    @property
    def problem(self) -> str | None:
        """What differs from the family's established verdict (``None``: as expected)."""
        if self.verdict == "not installed":
            return None
        return unexpected(self.module, self.verdict, self.failed)

    @property
    def as_expected(self) -> bool:
        return self.problem is None


def check(module: str, profile: str, limit: float) -> Row:
    """Run ``marlspec check`` on ``module`` in a child process and summarise its report."""
    row = Row(module)
    reason = missing_dependency(module)
    if reason is not None:
        row.verdict, row.note = "not installed", reason
        return row
    handle, name = tempfile.mkstemp(prefix="marlspec-pz-", suffix=".json")
    os.close(handle)
    out = Path(name)
    command = [sys.executable, "-m", "marlspec", "check", module, "--profile", profile]
    started = time.perf_counter()
    try:
        proc = subprocess.run(  # noqa: S603 - our own interpreter and CLI
            [*command, "--json", str(out)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=limit,
            check=False,
        )
    except subprocess.TimeoutExpired:
        row.verdict, row.note = "timeout", f"the whole check ran past --limit {limit:.0f} s"
        return row
    finally:
        row.seconds = time.perf_counter() - started
    try:
        report = json.loads(out.read_text() or "null")
    finally:
        out.unlink(missing_ok=True)
    if proc.returncode not in (0, 1) or not isinstance(report, dict):
        lines = (proc.stderr or "no output").strip().splitlines() or ["no output"]
        row.verdict, row.note = f"exit {proc.returncode}", lines[-1]
        return row
    row.verdict = report["verdict"]
    row.failed = sorted({v["clause"] for v in report["violations"]})
    row.warned = sorted({w["clause"] for w in report["warnings"]})
    row.unexercised = sorted(k for k, v in report["coverage"].items() if not v)
    return row


def _table(rows: list[Row]) -> str:
    head = ("env", "verdict", "fails", "warnings", "not exercised", "wall s", "expected")
    body = [
        (
            r.module.removeprefix("pettingzoo."),
            r.verdict,
            ",".join(r.failed) or "-",
            ",".join(r.warned) or "-",
            ",".join(r.unexercised) or "-",
            f"{r.seconds:.1f}",
            "yes" if r.as_expected else "NO",
        )
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip()
        for line in (head, *body)
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "only",
        nargs="*",
        help="families or env names to check (e.g. classic, rps_v2); default: all",
    )
    parser.add_argument("--profile", choices=("quick", "full"), default="quick")
    parser.add_argument(
        "--jobs", type=int, default=1, help="checks at a time (1 keeps the timings clean)"
    )
    parser.add_argument(
        "--limit", type=float, default=1800.0, help="wall-time bound per env, seconds"
    )
    args = parser.parse_args(argv)
    modules = [
        m
        for m in pettingzoo_envs()
        if not args.only or any(part in m.split(".") for part in args.only)
    ]
    if not modules:
        parser.error(f"no PettingZoo env matches {args.only}")
    print(
        f"marlspec check --profile {args.profile} on {len(modules)} PettingZoo envs "
        f"({args.jobs} at a time, {os.cpu_count()} cores)",
        flush=True,
    )
    started = time.perf_counter()

    def one(module: str) -> Row:
        row = check(module, args.profile, args.limit)
        print(f"  {module}: {row.verdict} ({row.seconds:.1f} s)", file=sys.stderr, flush=True)
        return row

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(one, modules))
    print(_table(rows))
    for row in rows:
        if row.note:
            print(f"{row.module}: {row.note}")
        if row.problem:
            print(row.problem)
        if row.problem and family(row.module) in MARLSPEC_BUGS:
            print(f"{row.module}: {MARLSPEC_BUGS[family(row.module)]}")
    print(f"total wall time {time.perf_counter() - started:.1f} s")
    return 0 if all(r.as_expected for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
