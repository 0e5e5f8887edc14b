"""Cost of bounding an env call: inline vs the CallGuard worker vs a thread per call.

Run: ``.venv/bin/python benchmarks/bench_timeout.py`` (part of ``make bench``).
"""

from __future__ import annotations

import statistics
import threading
import time

from marlspec.trainer.timeout import CallGuard


def noop() -> int:
    return 1


def per_call_us(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e6


def main() -> None:
    guard = CallGuard(1.0)

    def thread_per_call() -> None:
        worker = threading.Thread(target=noop)
        worker.start()
        worker.join()

    variants = {
        "inline (step_timeout=None)": noop,
        "CallGuard worker hand-off": lambda: guard.call("step", noop),
        "new thread per call": thread_per_call,
    }
    rounds: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(5):  # interleaved rounds, median per variant
        for name, fn in variants.items():
            rounds[name].append(per_call_us(fn, 1000))
    guard.close()
    for name, values in rounds.items():
        print(f"{name:<30} {statistics.median(values):8.2f} us/call")


if __name__ == "__main__":
    main()
