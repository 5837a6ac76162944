"""Where a learned policy trails ``kmeans-high`` on the sweep points of ``uavopt
reproduce --full``: per point, the paired Σ C(t) difference split by the terms of C(t),
the altitude each flies and their δ_th misses (RESULTS.md §9.3).

    python benchmarks/learned_vs_kmeans_high.py --policy han-matd3-randomized-v2 --seeds 0-4

Each (point, seed) runs the policy and ``kmeans-high`` on the same episode (200 slots);
the altitude is the UAVs' mean z after the first 20 slots (the climb from the initial
positions). A policy trained for one M is run only at the points with its M.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from rl.policy import load_policy
from rl.reproduce import PROFILES
from uavopt.io import format_table, parse_seeds
from uavopt.rollout import cost_terms, run_episode
from uavopt.scenario import ScenarioError


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="han-matd3-randomized-v2")
    p.add_argument("--seeds", default="0-4")
    args = p.parse_args()
    seeds = parse_seeds(args.seeds)
    pol = load_policy(args.policy)
    base = uavopt.load_scenario("calibrated-v1")
    rows = []
    for param, values in PROFILES["full"].sweeps.items():
        for value in values:
            try:
                sc = base.replace(**{param: value})
                pol.check(sc)
            except (ScenarioError, ValueError) as exc:
                print(f"skip {param}={value}: {exc}")
                continue
            d = {k: [] for k in ("cost", "latency", "energy", "similarity", "z_pol", "z_km",
                                 "miss_pol", "miss_km")}  # fmt: skip
            for seed in seeds:
                a = run_episode(sc, pol, seed, record=True)
                b = run_episode(sc, uavopt.policies.POLICIES["kmeans-high"], seed, record=True)
                ta, tb = cost_terms(sc, a.summary), cost_terms(sc, b.summary)
                d["cost"].append(a.summary["cost"] - b.summary["cost"])
                for k in ("latency", "energy", "similarity"):
                    d[k].append(ta[k] - tb[k])
                d["z_pol"].append(float(a.uav_path[21:, :, 2].mean()))
                d["z_km"].append(float(b.uav_path[21:, :, 2].mean()))
                d["miss_pol"].append(a.summary["violations"])
                d["miss_km"].append(b.summary["violations"])
            row = {"point": f"{param}={value:g}", **{k: float(np.mean(v)) for k, v in d.items()}}
            row["lower_in"] = f"{sum(c < 0 for c in d['cost'])}/{len(seeds)}"
            rows.append(row)
    print(
        f"{args.policy} minus kmeans-high, mean over seeds {list(seeds)} (Σ C and its "
        "terms: negative = the policy is better; z: mean altitude [m] after slot 20)"
    )
    print(format_table(rows, floatfmt=".3f"))


if __name__ == "__main__":
    main()
