"""Slots per second of two checkouts' ``uavopt.step``, timed in alternation.

    python benchmarks/model_ab.py OLD_ROOT NEW_ROOT [--batches 1,64,1024,4096] [--rounds 8]

``OLD_ROOT`` and ``NEW_ROOT`` are repository roots (folders holding ``uavopt/``), e.g.
a worktree of ``main`` and this checkout. Both step the same state and decision
(paper scale, calibrated-v1, the decisions of benchmarks/model_throughput.py) with
equal generators; rounds alternate between the two, so that whatever else runs on
the machine slows both alike. Prints the best and median round of each and whether
the two gave the same numbers (bit for bit, and the largest relative difference).
Any extra ``step`` keyword (``--step-kw threads=2``) goes to the new side only.
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._timing import load_package  # noqa: E402
from benchmarks.model_throughput import random_decision  # noqa: E402
from uavopt.io import format_table  # noqa: E402


def _leaves(x: object) -> list[np.ndarray]:
    if isinstance(x, dict):
        return [v for k in sorted(x) for v in _leaves(x[k])]
    if hasattr(x, "__dataclass_fields__"):
        return [v for k in x.__dataclass_fields__ for v in _leaves(getattr(x, k))]
    if isinstance(x, tuple | list):
        return [v for y in x for v in _leaves(y)]
    return [np.asarray(x)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--batches", default="1,64,1024,4096")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--seconds", type=float, default=0.5, help="length of one round")
    p.add_argument("--step-kw", action="append", default=[], help="KEY=INT for the new step")
    args = p.parse_args()
    kw = {k: int(v) for k, v in (s.split("=", 1) for s in args.step_kw)}
    sides = {
        "old": load_package("uavopt_old", args.old, "uavopt"),
        "new": load_package("uavopt_new", args.new, "uavopt"),
    }
    rows = []
    for batch in [int(b) for b in args.batches.split(",")]:
        inputs = {}
        for name, mod in sides.items():
            sc = mod.load_scenario("calibrated-v1")
            rng = np.random.default_rng(0)
            state = mod.reset(sc, rng, (batch,))
            inputs[name] = (sc, state, random_decision(sc, state, rng))
        outs = {}
        for name, mod in sides.items():
            sc, state, dec = inputs[name]
            extra = kw if name == "new" else {}
            outs[name] = _leaves(mod.step(sc, state, dec, np.random.default_rng(1), **extra))
        same = all(np.array_equal(a, b) for a, b in zip(*outs.values(), strict=True))
        diff = max(
            float(np.max(np.abs(a - b) / (np.abs(a) + 1e-300), initial=0.0))
            for a, b in zip(*outs.values(), strict=True)
            if a.dtype.kind == "f" and np.isfinite(a).all()
        )
        rates: dict[str, list[float]] = {k: [] for k in sides}
        for _ in range(args.rounds):
            for name, mod in sides.items():
                sc, state, dec = inputs[name]
                extra = kw if name == "new" else {}
                rng = np.random.default_rng(2)
                calls, start = 0, time.perf_counter()
                while (elapsed := time.perf_counter() - start) < args.seconds:
                    mod.step(sc, state, dec, rng, **extra)
                    calls += 1
                rates[name].append(calls * batch / elapsed)
        best = {k: max(v) for k, v in rates.items()}
        rows.append(
            [
                batch,
                f"{best['old']:,.0f}",
                f"{best['new']:,.0f}",
                f"{statistics.median(rates['old']):,.0f}",
                f"{statistics.median(rates['new']):,.0f}",
                f"{best['new'] / best['old']:.2f}",
                "yes" if same else f"no ({diff:.1e})",
            ]
        )
    print(f"uavopt.step slots/s, calibrated-v1, old={args.old} new={args.new} {kw or ''}")
    head = ["batch", "old best", "new best", "old median", "new median", "speed-up", "same bits"]
    print(format_table([dict(zip(head, r, strict=True)) for r in rows]))


if __name__ == "__main__":
    main()
