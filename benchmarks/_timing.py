"""The timing helper the benchmark scripts share."""

import time
from collections.abc import Callable


def best_rate(fn: Callable[[], object], seconds: float, per_call: float = 1.0) -> float:
    """Calls of ``fn`` per second times ``per_call``: the best of 3 windows of
    ``seconds / 3`` each (the least disturbed by the rest of the machine)."""
    best = 0.0
    for _ in range(3):
        calls, start = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - start) < seconds / 3:
            fn()
            calls += 1
        best = max(best, calls * per_call / elapsed)
    return best
