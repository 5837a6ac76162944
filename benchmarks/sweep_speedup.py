"""The sweep on 2 local worker processes against 1, side by side.

    python benchmarks/sweep_speedup.py [--workers 2] [--seeds 0-2]
    python benchmarks/sweep_speedup.py --methods nsga2,mpc --param n_mt=10 --seeds 0-1

The same sweep (calibrated-v1, by default n_mt 6-14 with greedy and k-means, the
scenario's horizon) runs with 1 worker (in this process) and with ``--workers``
processes, each into a fresh folder; prints both wall times and their ratio, and
checks that the rows agree (everything but the wall time). The default's episodes
take a fraction of a second each, so it measures the engine's overhead as much as
its parallelism; ``--methods nsga2,mpc`` measures episodes of a minute or more.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers.sweep import SweepSpec, run_sweep
from solvers.sweep_cli import check_methods, param_values
from uavopt.io import parse_seeds
from uavopt.scenario import ScenarioError


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seeds", default="0-2")
    p.add_argument("--methods", default="greedy,kmeans", help="comma list (uavopt sweep's)")
    p.add_argument("--param", default="n_mt=6,8,10,12,14", help="NAME=V1,V2,... (one)")
    args = p.parse_args()
    name, points = param_values(args.param)
    base = uavopt.load_scenario("calibrated-v1")
    methods = tuple(args.methods.split(","))
    check_methods(methods)
    spec = SweepSpec(base, {name: points}, methods, tuple(parse_seeds(args.seeds)))
    try:
        for v in points:
            spec.point(name, v)
    except ScenarioError as exc:
        p.error(f"--param: {exc}")
    walls, rows = {}, {}
    for w in (1, args.workers):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            out, _ = run_sweep(spec, Path(d), workers=w)
            walls[w] = time.perf_counter() - t0
            rows[w] = [{k: v for k, v in r.items() if k != "time"} for r in out]
        print(f"{w} worker(s): {len(out)} episodes in {walls[w]:.1f} s", flush=True)
    assert rows[1] == rows[args.workers], "the rows differ between worker counts"
    print(f"speed-up of {args.workers} workers over 1: {walls[1] / walls[args.workers]:.2f}x "
          "(same rows)")  # fmt: skip


if __name__ == "__main__":
    main()
