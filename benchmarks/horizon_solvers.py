"""Horizon solvers side by side on the same seeds: the clairvoyant CasADi planner at
T = 50, 100, 200, MPC, per-slot NSGA-II and the two heuristics.

    python benchmarks/horizon_solvers.py [--seeds 0-2] [--horizons 50,100,200]
        [--scenario calibrated-v1] [--full 50] [--compare-horizon 200]

For every method and seed the episode is run through ``solvers.episodes.solve_episode``
(the code of ``uavopt solve``): ``cost`` is Σ_t C(t) of the executed, integer-feasible
episode from ``uavopt.step``. Planner rows give IPOPT's time (``plan s``), the slot
completion's time, the relaxed objective and the episode wall time; ``--full T``
also times the single whole-horizon program (``segment=None``) at those horizons.
The planner completes exactly (``solve_slot`` branch and bound, at most 30
relaxations per slot), MPC greedily (the ``uavopt solve`` defaults). Printed
beside them: whether T = 200 is planned in ≤ 30 s, MPC runs ≥ 10× real time (T dt /
wall) and the planner's cost is ≥ 10 % below NSGA-II's.
"""

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers.episodes import solve_episode
from solvers.nsga2 import NSGA2Config
from solvers.planner import PlannerConfig
from uavopt.io import format_table, parse_seeds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenario", default="calibrated-v1")
    ap.add_argument("--seeds", default="0-2")
    ap.add_argument("--horizons", default="50,100,200", help="planner horizons")
    ap.add_argument("--full", default="", help="horizons for the whole-horizon program too")
    ap.add_argument("--compare-horizon", type=int, default=200, help="T of the method table")
    args = ap.parse_args()
    sc = uavopt.load_scenario(args.scenario)
    seeds = parse_seeds(args.seeds)
    horizons = [int(h) for h in args.horizons.split(",") if h]
    full = [int(h) for h in args.full.split(",") if h]
    base = PlannerConfig()
    opts = {"nsga2": NSGA2Config(), "planner": replace(base, completion="exact")}
    mpc_opts = {"nsga2": NSGA2Config(), "planner": replace(base, completion="greedy")}
    print(f"scenario {sc.name}, seeds {seeds}, planner {base}")

    def run(method, horizon, options):
        rows = []
        for seed in seeds:
            row, *_ = solve_episode(sc, method, seed, horizon, options)
            rows.append(row)
            print(
                f"  {method:8s} T={horizon:4d} seed {seed}: cost {row['cost']:.4f}, "
                f"{row['time']:.1f} s",
                flush=True,
            )
        return rows

    # 1. planner wall time and objective over T
    table = []
    for horizon in horizons:
        variants = [("segmented", opts)]
        if horizon in full:
            variants.append(("whole", {**opts, "planner": replace(opts["planner"], segment=None)}))
        for name, o in variants:
            rows = run("planner", horizon, o)
            table.append(
                {
                    "T": horizon,
                    "program": name,
                    "plan s": np.mean([r["plan_time"] for r in rows]),
                    "complete s": np.mean([r["complete_time"] for r in rows]),
                    "wall s": np.mean([r["time"] for r in rows]),
                    "relaxed": np.mean([r["relaxed_cost"] for r in rows]),
                    "cost": np.mean([r["cost"] for r in rows]),
                    "ipopt": ";".join(sorted({r["ipopt_status"] for r in rows})),
                }
            )
    print("\nclairvoyant planner (means over seeds; IPOPT + MUMPS)")
    print(format_table(table, floatfmt=".4g"))

    # 2. every method at one horizon
    t = args.compare_horizon
    results = {}
    for method in ["greedy", "kmeans", "nsga2", "mpc", "planner"]:
        results[method] = run(method, t, mpc_opts if method == "mpc" else opts)
    rows = []
    for method, rs in results.items():
        wall = np.mean([r["time"] for r in rs])
        rows.append(
            {
                "method": method,
                "cost": np.mean([r["cost"] for r in rs]),
                "cost sd": np.std([r["cost"] for r in rs]),
                "similarity": np.mean([r["similarity"] for r in rs]),
                "latency": np.mean([r["latency"] for r in rs]),
                "violations": np.mean([r["violations"] for r in rs]),
                "wall s": wall,
                "ms/slot": 1e3 * wall / t,
                "x real time": t * sc.dt / wall,
            }
        )
    print(f"\nall methods, T = {t} (means over seeds {seeds})")
    print(format_table(rows, floatfmt=".4g"))
    cost = {r["method"]: r["cost"] for r in rows}
    below = (cost["nsga2"] - cost["planner"]) / abs(cost["nsga2"])
    print(f"\nplanner cost below NSGA-II's by {100 * below:.2f} % (target >= 10 %)")
    vs_km = (cost["kmeans"] - cost["planner"]) / abs(cost["kmeans"])
    print(f"planner cost below k-means hover's by {100 * vs_km:.2f} %")
    mpc_wall = np.mean([r["time"] for r in results["mpc"]])
    print(
        f"MPC: {t * sc.dt / mpc_wall:.1f}x real time, {mpc_wall:.1f} s per {t}-slot episode "
        "(target >= 10x, <= 20 s)"
    )
    seg = [r for r in table if r["T"] == max(horizons) and r["program"] == "segmented"]
    if seg:
        print(
            f"planner T = {max(horizons)}: {seg[0]['plan s']:.1f} s in IPOPT, "
            f"{seg[0]['wall s']:.1f} s with completion (target <= 30 s planned)"
        )


if __name__ == "__main__":
    main()
