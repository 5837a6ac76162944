"""The thread pool :func:`uavopt.step` splits a large numpy batch over.

numpy releases the GIL inside its loops, so contiguous chunks of one batch evaluate
on threads at once while the calling thread does other work (:func:`run_chunks`).
Below :data:`THREAD_MIN_ROWS` rows the threads lose more to the GIL (held between
numpy's calls, which are short at small chunks) than they gain; the measurement that
set it is in the README (``benchmarks/model_ab.py ... --step-kw threads=1``).
"""

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numpy as np

__all__ = ["THREAD_MIN_ROWS", "default_threads", "run_chunks"]

#: Batch rows from which :func:`uavopt.step` (numpy) splits its batch over threads
#: when ``threads`` is left at ``None``.
THREAD_MIN_ROWS = 8192

_POOLS: dict[tuple[int, int], ThreadPoolExecutor] = {}

T = TypeVar("T")


def _pool(threads: int) -> ThreadPoolExecutor:
    """A process-wide pool of ``threads`` workers, started on first use. Keyed by
    the process id too: a forked child inherits the dict but not the threads."""
    key = (os.getpid(), threads)
    if key not in _POOLS:
        _POOLS[key] = ThreadPoolExecutor(threads, thread_name_prefix="uavopt-step")
    return _POOLS[key]


def default_threads(rows: int) -> int:
    """Threads :func:`uavopt.step` uses for a numpy batch of ``rows`` entries by
    default: up to 2 (the CPUs this process may use) from :data:`THREAD_MIN_ROWS`
    rows on."""
    if rows < THREAD_MIN_ROWS:
        return 1
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(2, cpus or 1))


def run_chunks(
    fn: Callable[[slice], T], rows: int, threads: int, meanwhile: Callable[[], Any]
) -> tuple[list[T], Any]:
    """``fn`` on ``threads`` contiguous row slices of ``range(rows)`` on the pool,
    while ``meanwhile()`` runs on the calling thread.

    Returns the slices' results in row order and ``meanwhile``'s. A chunk's error is
    re-raised here, after ``meanwhile`` has run.
    """
    edges = np.linspace(0, rows, threads + 1).astype(int)
    futures = [_pool(threads).submit(fn, slice(edges[i], edges[i + 1])) for i in range(threads)]
    try:
        extra = meanwhile()
    finally:
        parts = [f.result() for f in futures]
    return parts, extra
