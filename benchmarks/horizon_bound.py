"""The certified horizon lower bound (``solvers.horizon_bound``) against achieved
episodes on the same seeds: how tight it is.

    python benchmarks/horizon_bound.py [--scenario calibrated-v1] [--seeds 0-2]
        [--horizon 200] [--nodes 1]

Prints per seed the bound on Σ_t C(t) (valid for every policy), the k-means and
greedy episodes' Σ C(t), and the bound's gap to the best of them; MPC and the
planner are in ``benchmarks/horizon_solvers.py`` (their rows are slower to compute).
"""

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers.horizon_bound import horizon_lower_bound
from uavopt.io import parse_seeds
from uavopt.rollout import run_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="calibrated-v1")
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--horizon", type=int, default=200)
    ap.add_argument("--nodes", type=int, default=1)
    args = ap.parse_args()
    sc = uavopt.load_scenario(args.scenario)
    print(f"{'seed':>4} {'bound':>9} {'kmeans':>9} {'greedy':>9} {'gap':>7} {'time':>7}")
    for seed in parse_seeds(args.seeds):
        start = time.perf_counter()
        hb = horizon_lower_bound(sc, seed, args.horizon, nodes=args.nodes)
        spent = time.perf_counter() - start
        costs = {name: run_episode(sc, uavopt.policies.POLICIES[name], seed, args.horizon)
                 .summary["cost"] for name in ("kmeans", "greedy")}  # fmt: skip
        best = min(costs.values())
        gap = (best - hb.bound) / abs(best)
        print(f"{seed:>4} {hb.bound:9.3f} {costs['kmeans']:9.3f} {costs['greedy']:9.3f} "
              f"{gap:7.1%} {spent:6.1f}s")  # fmt: skip
    print("gap: (best heuristic - bound) / |best heuristic|")


if __name__ == "__main__":
    main()
