"""The helpers the benchmark scripts share: timing, and loading another checkout."""

import importlib.util
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType


def load_package(alias: str, root: Path, package: str) -> ModuleType:
    """``root/package`` imported as the package ``alias``, beside this checkout's
    own ``package`` (for side-by-side timings of two checkouts in one process)."""
    spec = importlib.util.spec_from_file_location(
        alias, root / package / "__init__.py", submodule_search_locations=[str(root / package)]
    )
    if spec is None or spec.loader is None:
        raise SystemExit(f"no {package} package under {root}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[alias] = mod
    spec.loader.exec_module(mod)
    return mod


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
