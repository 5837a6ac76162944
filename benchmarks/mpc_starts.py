"""MPC's warm starts side by side (RESULTS.md §10): episodes of ``solvers.mpc`` with
each re-plan started from the shifted previous plan only (``shift``, the single-start
MPC of earlier versions), from both it and k-means' path (``both``, the default), or
from k-means' path only (``heuristic``), beside k-means hover itself.

    python benchmarks/mpc_starts.py --n-mt 8 --seeds 1 [--starts shift,both]
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers import mpc
from solvers.config import PlannerConfig
from uavopt.io import parse_seeds
from uavopt.rollout import run_episode

STARTS = {"shift": ("shift",), "both": ("shift", "heuristic"), "heuristic": ("heuristic",)}
COLS = ("return", "cost", "violations", "energy", "similarity", "sem_ok")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-mt", type=int, default=10)
    p.add_argument("--seeds", default="0")
    p.add_argument("--starts", default="shift,both")
    args = p.parse_args()
    sc = uavopt.load_scenario("calibrated-v1", n_mt=args.n_mt)
    for seed in parse_seeds(args.seeds):
        km = run_episode(sc, uavopt.policies.kmeans_hover, seed).summary
        print(f"M={args.n_mt} seed {seed} kmeans: " + ", ".join(f"{c} {km[c]:.4g}" for c in COLS))
        for name in args.starts.split(","):
            t0 = time.perf_counter()
            res = mpc(sc, seed, None, PlannerConfig(mpc_starts=STARTS[name]))
            s = res.summary
            cells = ", ".join(f"{c} {s[c]:.4g}" for c in COLS)
            wall = time.perf_counter() - t0
            print(f"M={args.n_mt} seed {seed} mpc {name}: {cells} ({wall:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
