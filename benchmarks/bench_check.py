"""``marlspec check --profile quick`` against PettingZoo's own tests, in one run.

Run: ``.venv/bin/python benchmarks/bench_check.py`` (part of ``make bench``; ``--rounds N`` for
more timing rounds). Two tables:

1. **Wall time** on the same envs, median of ``--rounds`` interleaved rounds: the CLI
   ``python -m marlspec check TARGET --profile quick`` as a user runs it (a fresh interpreter,
   which starts the env's child process), the ``check_env`` time the report itself records, and
   PettingZoo's ``parallel_api_test(env, num_cycles=1000)`` + ``parallel_seed_test(env_fn,
   num_cycles=500)`` (their defaults) called in this process, as a test suite calls them. The
   envs: the bundled 3-agent ``RendezvousEnv``, PettingZoo's ``rps_v2`` (2 agents) and
   ``multiwalker_v10`` (3 agents, with the genuine ``state()`` bug of ``docs/findings.md``).
   The quick profile's goal (issue #3): <= 10 s wall on a small 3-agent env on 2 cores.
2. **Mutants caught**: every parallel mutant of ``conformance/envs/mutants.py`` (``ENV_MUTANTS``
   + ``DET_MUTANTS``). marlspec catches one when ``marlspec check`` exits 1 naming the mutant's
   ``CLAUSE`` (SHOULD-level mutants are checked with ``--strict``, the hanging one with
   ``--timeout 1``, as in ``tests/test_check_corpus.py``); PettingZoo catches one when
   ``parallel_api_test`` or ``parallel_seed_test`` raises. PettingZoo's tests have no time bound:
   a run still going after ``HANG_S`` seconds is counted as missed (hung) and then released.
   The warnings PettingZoo's tests emit are shown but are not catches.

3. **Time to fail** (issue #14): every single-bug env of the corpus (``conformance/envs``:
   ``mutants.py``, ``mutants_aec.py``, ``mutants_gym.py``, ``mutants_long.py``), each checked
   right after its reference env passes (``ReferenceEnv``, ``ReferenceAecEnv``,
   ``ReferenceGymEnv``, ``RendezvousEnv`` for the 50-step ``mutants_long.py``), so each ratio is
   measured side by side on the same (shared, noisy) machine. Times are the ``check_env``
   seconds the report records (the CLI wall, which adds the interpreter start, is shown too).
   The goals: median time to fail <= 2x the median time to pass, and every fail <= 10 s wall.
   ``--only time-to-fail`` runs this table alone.

4. **Reading a child's message** (``--only wire``, ~2 s): ``conformance/wire.py``'s frame reader
   (``SO_PASSCRED`` on the parent's end, ``recvmsg`` checking each piece's sender, a deadline)
   against ``multiprocessing.connection.Connection.recv_bytes``, as the checker's parent reads
   its children: a 300-byte frame sent to an echo child over a socketpair, waited for with
   ``multiprocessing.connection.wait``, the reply read. Each reader has its own socketpair
   (``SO_PASSCRED`` only on the wire reader's), both served by one echo child (so that where
   the scheduler puts the child affects both alike), the two interleaved in ``--wire-rounds``
   rounds of ``--wire-trips`` round trips (the order rotating); the report gives the median µs
   a round trip of each and the median of the rounds' differences, which is the cost per
   message read (one read per round trip differs).

Speed and counts are measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

from pettingzoo.classic import rps_v2
from pettingzoo.sisl import multiwalker_v10
from pettingzoo.test import parallel_api_test, parallel_seed_test
from pettingzoo.utils.env import ParallelEnv

from marlspec.conformance import wire
from marlspec.envs.rendezvous import RendezvousEnv
from marlspec.spec.clauses import CLAUSES, Level

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "conformance" / "envs"))
import mutants  # noqa: E402

API_CYCLES = 1000
SEED_CYCLES = 500
HANG_S = 10.0
GOAL_S = 10.0

ENVS: dict[str, tuple[str, Callable[[], Any]]] = {
    "rendezvous (3 agents)": ("marlspec.envs.rendezvous:RendezvousEnv", RendezvousEnv),
    "rps_v2 (2 agents)": ("pettingzoo.classic.rps_v2", rps_v2.parallel_env),
    "multiwalker_v10 (3 agents)": ("pettingzoo.sisl.multiwalker_v10", multiwalker_v10.parallel_env),
}


@dataclass(frozen=True)
class CliRun:
    seconds: float
    returncode: int
    report: dict[str, Any] | None

    @property
    def failed(self) -> set[str]:
        return {v["clause"] for v in (self.report or {}).get("violations", [])}


def marlspec_check(target: str, *extra: str) -> CliRun:
    """``python -m marlspec check TARGET --profile quick [extra]``, timed from outside."""
    handle, name = tempfile.mkstemp(prefix="bench-check-", suffix=".json")
    os.close(handle)
    out = Path(name)
    command = [sys.executable, "-m", "marlspec", "check", target, "--profile", "quick"]
    started = time.perf_counter()
    proc = subprocess.run(
        [*command, "--json", str(out), *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    seconds = time.perf_counter() - started
    try:
        text = out.read_text()
    finally:
        out.unlink(missing_ok=True)
    return CliRun(seconds, proc.returncode, json.loads(text) if text else None)


@dataclass(frozen=True)
class PzRun:
    seconds: float
    error: str | None
    """``None``: both tests passed; else what raised (or that the run hung)."""
    warned: tuple[str, ...]


def pettingzoo_tests(env_fn: Callable[[], Any], on_hang: Callable[[], None] | None = None) -> PzRun:
    """``parallel_api_test`` + ``parallel_seed_test`` on ``env_fn``'s env, in a worker thread
    so that a hanging env is noticed (after ``HANG_S``) and released with ``on_hang``."""
    result: dict[str, Any] = {"error": None, "warned": ()}

    def run() -> None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    parallel_api_test(env_fn(), num_cycles=API_CYCLES)
                    parallel_seed_test(env_fn, num_cycles=SEED_CYCLES)
            except BaseException as err:  # any exception is PettingZoo's test failing
                result["error"] = f"{type(err).__name__}: {err}"[:56]
        result["warned"] = tuple(
            dict.fromkeys(str(w.message)[:45] for w in caught if w.category is UserWarning)
        )

    worker = threading.Thread(target=run, daemon=True)
    started = time.perf_counter()
    worker.start()
    worker.join(HANG_S)
    if worker.is_alive():
        seconds = time.perf_counter() - started
        if on_hang is not None:
            on_hang()
        worker.join()
        return PzRun(seconds, f"hung for {HANG_S:.0f} s (no time bound)", ())
    return PzRun(time.perf_counter() - started, result["error"], result["warned"])


def _fmt(values: list[float]) -> str:
    return f"{statistics.median(values):6.2f} s"


def timing_table(rounds: int) -> None:
    cli: dict[str, list[CliRun]] = {name: [] for name in ENVS}
    pz: dict[str, list[PzRun]] = {name: [] for name in ENVS}
    for _ in range(rounds):  # interleaved: each round runs every variant once
        for name, (target, env_fn) in ENVS.items():
            cli[name].append(marlspec_check(target))
            pz[name].append(pettingzoo_tests(env_fn))
    head = ("env", "marlspec CLI wall", "check_env", "verdict", "PZ api+seed", "PZ verdict")
    rows = []
    for name in ENVS:
        last = cli[name][-1]
        verdict = (last.report or {}).get("verdict", f"exit {last.returncode}")
        if last.failed:
            verdict += f" ({','.join(sorted(last.failed))})"
        inner = [float((r.report or {}).get("seconds", "nan")) for r in cli[name]]
        pz_last = pz[name][-1]
        rows.append(
            (
                name,
                _fmt([r.seconds for r in cli[name]]),
                _fmt(inner),
                verdict,
                _fmt([r.seconds for r in pz[name]]),
                "pass" if pz_last.error is None else f"fail ({pz_last.error})",
            )
        )
    _print_table(head, rows)
    walls = [r.seconds for r in cli["rendezvous (3 agents)"]]
    goal = "met" if max(walls) <= GOAL_S else "NOT met"
    print(
        f"quick profile goal (<= {GOAL_S:.0f} s wall on a small 3-agent env, "
        f"{os.cpu_count()} cores): rendezvous {statistics.median(walls):.2f} s median, "
        f"{max(walls):.2f} s worst of {rounds}: {goal}"
    )


def _parallel_mutants() -> list[type[Any]]:
    return [m for m in (*mutants.ENV_MUTANTS, *mutants.DET_MUTANTS) if issubclass(m, ParallelEnv)]


def _marlspec_on_mutant(mutant: type[Any]) -> CliRun:
    extra: list[str] = []
    if CLAUSES[mutant.CLAUSE].level is Level.SHOULD:
        extra.append("--strict")
    if mutant.CLAUSE == "TO-1":
        extra += ["--timeout", "1"]
    return marlspec_check(f"conformance/envs/mutants.py:{mutant.__name__}", *extra)


def _pz_verdict(run: PzRun) -> str:
    if run.error is None:
        return "missed"
    if run.error.startswith("hung"):
        return f"missed: {run.error}"
    return f"caught: {run.error}"


def mutant_table() -> None:
    corpus = _parallel_mutants()
    with ThreadPoolExecutor(max_workers=2) as pool:  # the CLI runs; PettingZoo's run below
        ours = dict(zip(corpus, pool.map(_marlspec_on_mutant, corpus), strict=True))
    theirs = {}
    for mutant in corpus:
        release = getattr(mutant, "release", None)
        theirs[mutant] = pettingzoo_tests(mutant, on_hang=release.set if release else None)
        if release is not None:
            release.clear()
    head = ("mutant", "clause", "marlspec", "PettingZoo", "PettingZoo warned")
    rows = []
    for mutant in corpus:
        run, pz = ours[mutant], theirs[mutant]
        caught = run.returncode == 1 and mutant.CLAUSE in run.failed
        got = ",".join(sorted(run.failed)) or (run.report or {}).get("verdict", "?")
        rows.append(
            (
                mutant.__name__,
                mutant.CLAUSE,
                "caught" if caught else f"missed (exit {run.returncode}, {got})",
                _pz_verdict(pz),
                "; ".join(pz.warned) or "-",
            )
        )
    _print_table(head, rows)
    n_ours = sum(r[2] == "caught" for r in rows)
    n_theirs = sum(r[3].startswith("caught") for r in rows)
    print(f"caught: marlspec {n_ours}/{len(rows)}, PettingZoo {n_theirs}/{len(rows)}")


FAIL_RATIO_GOAL = 2.0
CORPUS_REFERENCES = {
    "mutants": "conformance/envs/reference.py:ReferenceEnv",
    "mutants_aec": "conformance/envs/reference_aec.py:ReferenceAecEnv",
    "mutants_gym": "conformance/envs/reference_gym.py:ReferenceGymEnv",
    "mutants_long": "marlspec.envs.rendezvous:RendezvousEnv",
}
"""Each mutant module of the corpus, and the reference env its mutants are timed against."""


def _corpus() -> list[tuple[str, type[Any]]]:
    import importlib

    found = []
    for module_name in CORPUS_REFERENCES:
        module = importlib.import_module(module_name)
        for obj in vars(module).values():
            if isinstance(obj, type) and obj.__module__ == module_name and "CLAUSE" in vars(obj):
                found.append((module_name, obj))
    return found


def _check_mutant(module_name: str, mutant: type[Any]) -> CliRun:
    extra: list[str] = []
    if CLAUSES[mutant.CLAUSE].level is Level.SHOULD:
        extra.append("--strict")
    if mutant.CLAUSE == "TO-1":
        extra += ["--timeout", "1"]
    return marlspec_check(f"conformance/envs/{module_name}.py:{mutant.__name__}", *extra)


def time_to_fail_table() -> None:
    head = ("mutant", "clause", "verdict", "runs", "fail s", "pass s", "ratio", "fail wall")
    rows = []
    fails: list[float] = []
    passes: list[float] = []
    walls: list[float] = []
    ratios: list[float] = []
    for module_name, mutant in _corpus():  # the reference, then its mutant: side by side
        ref = marlspec_check(CORPUS_REFERENCES[module_name])
        run = _check_mutant(module_name, mutant)
        ref_s = float((ref.report or {}).get("seconds", "nan"))
        fail_s = float((run.report or {}).get("seconds", "nan"))
        caught = run.returncode == 1 and mutant.CLAUSE in run.failed
        fails.append(fail_s)
        passes.append(ref_s)
        walls.append(run.seconds)
        ratios.append(fail_s / ref_s)
        rows.append(
            (
                f"{module_name}:{mutant.__name__}",
                mutant.CLAUSE,
                "fail" if caught else f"MISSED (exit {run.returncode})",
                str((run.report or {}).get("runs", "?")),
                f"{fail_s:.2f}",
                f"{ref_s:.2f}",
                f"{fail_s / ref_s:.2f}",
                f"{run.seconds:.2f}",
            )
        )
    _print_table(head, rows)
    fail_med, pass_med = statistics.median(fails), statistics.median(passes)
    ratio = fail_med / pass_med
    met = ratio <= FAIL_RATIO_GOAL and max(walls) <= GOAL_S
    print(
        f"time to fail over {len(rows)} single-bug envs: median fail {fail_med:.2f} s, median "
        f"pass {pass_med:.2f} s, ratio {ratio:.2f} (median of per-mutant ratios "
        f"{statistics.median(ratios):.2f}); slowest fail {max(walls):.2f} s wall; goal (ratio <= "
        f"{FAIL_RATIO_GOAL:.0f}, every fail <= {GOAL_S:.0f} s wall): {'met' if met else 'NOT met'}"
    )


WIRE_BYTES = 300
ECHO = """\
import select
import sys
from multiprocessing.connection import Connection
conns = [Connection(int(fd)) for fd in sys.argv[1:]]
while conns:
    for conn in select.select(conns, [], [])[0]:
        try:
            message = conn.recv_bytes()
        except EOFError:
            conns.remove(conn)
            continue
        conn.send_bytes(message)
"""
"""The echo child: each frame it reads on any of its sockets, written back on that socket
(``Connection`` frames, as a child's)."""


def _round_trips(conn: Connection, sock: socket.socket, pid: int, trips: int, reader: str) -> float:
    """µs a round trip: ``trips`` frames sent on ``conn``, each reply waited for and read by
    ``reader`` (``"wire"``: :func:`wire.read_message` on ``sock``; else ``recv_bytes``)."""
    message = bytes(WIRE_BYTES)
    started = time.perf_counter()
    if reader == "wire":
        for _ in range(trips):
            conn.send_bytes(message)
            wait([conn], 5.0)
            wire.read_message(sock, pid, 1 << 20)
    else:
        for _ in range(trips):
            conn.send_bytes(message)
            wait([conn], 5.0)
            conn.recv_bytes()
    return (time.perf_counter() - started) / trips * 1e6


def wire_table(rounds: int, trips: int) -> None:
    labels = {
        "wire": "wire.read_message (SO_PASSCRED + recvmsg)",
        "recv_bytes": "Connection.recv_bytes",
    }
    pairs = {name: socket.socketpair() for name in labels}
    wire.pass_credentials(pairs["wire"][0])  # as the checker's parent does; not recv_bytes'
    theirs = [pair[1].fileno() for pair in pairs.values()]
    child = subprocess.Popen([sys.executable, "-c", ECHO, *map(str, theirs)], pass_fds=theirs)
    conns = {name: Connection(os.dup(pair[0].fileno())) for name, pair in pairs.items()}
    for pair in pairs.values():
        pair[1].close()
    times: dict[str, list[float]] = {name: [] for name in labels}
    try:
        for name in labels:  # warm-up: the child's start, caches
            _round_trips(conns[name], pairs[name][0], child.pid, max(1, trips // 10), name)
        order = list(labels)
        for i in range(rounds):  # interleaved: each round runs each reader once
            for name in order[i % 2 :] + order[: i % 2]:
                times[name].append(
                    _round_trips(conns[name], pairs[name][0], child.pid, trips, name)
                )
    finally:
        for name in labels:
            conns[name].close()
            pairs[name][0].close()
        child.wait(10)
    print(
        f"a {WIRE_BYTES}-byte frame to an echo child and back over a socketpair; {rounds} "
        f"interleaved rounds of {trips} round trips, median (min..max over rounds)"
    )
    for name, values in times.items():
        print(
            f"  {labels[name]:<42} {statistics.median(values):6.1f} µs a round trip "
            f"({min(values):.1f}..{max(values):.1f})"
        )
    diffs = [a - b for a, b in zip(times["wire"], times["recv_bytes"], strict=True)]
    print(
        f"wire reader: {statistics.median(times['wire']):.1f} against "
        f"{statistics.median(times['recv_bytes']):.1f} µs a round trip for recv_bytes: "
        f"{statistics.median(diffs):+.1f} µs a message read (median of the rounds' "
        f"differences, {min(diffs):+.1f}..{max(diffs):+.1f})"
    )


def _print_table(head: tuple[str, ...], rows: list[tuple[str, ...]]) -> None:
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    for i, line in enumerate((head, *rows)):
        print("  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip())
        if i == 0:
            print("  ".join("-" * w for w in widths))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3, help="timing rounds (median)")
    parser.add_argument(
        "--only", choices=("timing", "mutants", "time-to-fail", "wire"), help="run one table only"
    )
    parser.add_argument("--wire-rounds", type=int, default=200, help="rounds of the wire table")
    parser.add_argument("--wire-trips", type=int, default=100, help="round trips per round")
    args = parser.parse_args()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"marlspec check --profile quick vs PettingZoo parallel_api_test(num_cycles={API_CYCLES})"
        f" + parallel_seed_test(num_cycles={SEED_CYCLES}); {os.cpu_count()} cores, "
        f"load average {load:.1f} at start"
    )
    if args.only in (None, "timing"):
        print()
        timing_table(max(1, args.rounds))
    if args.only in (None, "mutants"):
        print()
        mutant_table()
    if args.only in (None, "time-to-fail"):
        print()
        time_to_fail_table()
    if args.only in (None, "wire"):
        print()
        wire_table(max(1, args.wire_rounds), max(1, args.wire_trips))


if __name__ == "__main__":
    main()
