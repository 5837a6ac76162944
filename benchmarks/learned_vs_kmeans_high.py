"""Where a learned policy trails ``kmeans-high`` on the sweep points of ``uavopt
reproduce --full``: per point, the paired Σ C(t) difference split by the terms of C(t),
the altitude each flies, their δ_th misses, the share of tasks each migrates and the
tasks on the busiest UAV (RESULTS.md §9.3).

    python benchmarks/learned_vs_kmeans_high.py --policy han-matd3-randomized-v2 --seeds 0-4
    python benchmarks/learned_vs_kmeans_high.py --per-seed --points n_mt=10,n_mt=14
    python benchmarks/learned_vs_kmeans_high.py --points n_mt=10,n_mt=14 --variant kkt-no-migration

``--variant``: the policy as it is (``as-is``, default); its offloading and migration
with the exact shares of :func:`solvers.allocate` (``kkt``); or its offloading with
migration removed and the exact shares (``kkt-no-migration``). The last two differ in
the migration alone, which isolates what it costs or gains.

Each (point, seed) runs the policy and ``kmeans-high`` on the same episode (200 slots);
the altitude is the UAVs' mean z after the first 20 slots (the climb from the initial
positions); "migrated" is the share of tasks executed on another UAV than the one
they were offloaded to, and "busiest" the mean over slots of the number of tasks the
busiest UAV executes. A policy trained for one M is run only at the points with its M.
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


class _Load:
    """``run_episode``'s ``on_slot``: counts migrated tasks and the busiest UAV's load."""

    def __init__(self, n_uav: int) -> None:
        self.n_uav, self.moved, self.tasks, self.peaks = n_uav, 0, 0, []

    def __call__(self, _t, _state, d, _met, _next) -> None:
        off, mig = np.asarray(d.offload), np.asarray(d.migrate)
        self.moved += int(((mig >= 0) & (mig != off)).sum())
        self.tasks += off.size
        ex = np.where(mig >= 0, mig, off)  # the executing UAV, -1 local
        self.peaks.append(int(np.bincount(ex[ex >= 0], minlength=self.n_uav).max()))

    def migrated(self) -> float:
        return self.moved / self.tasks

    def busiest(self) -> float:
        return float(np.mean(self.peaks))


class _Reshared:
    """``policy``'s offloading (and migration, when ``keep_migration``) with the exact
    shares of :func:`solvers.allocate` (``"kkt"``) and its flight."""

    def __init__(self, policy, keep_migration: bool) -> None:
        self.policy, self.keep = policy, keep_migration

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, sc, state):
        from solvers import allocate

        d = self.policy(sc, state)
        migrate = d.migrate if self.keep else np.full_like(np.asarray(d.migrate), -1)
        return allocate(sc, state, d.offload, migrate, "kkt", d.flight).decision


def _same(text: str, param: str, value: float) -> bool:
    """Whether ``--points`` entry ``text`` (``NAME=VALUE``) names this point."""
    name, _, v = text.partition("=")
    try:
        return name == param and float(v) == float(value)
    except ValueError:
        sys.exit(f"--points: expected NAME=VALUE entries, got {text!r}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="han-matd3-randomized-v2")
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--points", default="", help="only these, e.g. n_mt=10,f_uav=2.5e9")
    p.add_argument("--per-seed", action="store_true", help="one row per seed, not means")
    p.add_argument("--variant", default="as-is", choices=("as-is", "kkt", "kkt-no-migration"))
    args = p.parse_args()
    only = {x.strip() for x in args.points.split(",") if x.strip()}
    seeds = parse_seeds(args.seeds)
    learned = load_policy(args.policy)
    pol = learned if args.variant == "as-is" else _Reshared(learned, args.variant == "kkt")
    base = uavopt.load_scenario("calibrated-v1")
    rows = []
    for param, values in PROFILES["full"].sweeps.items():
        for value in values:
            if only and not any(_same(o, param, value) for o in only):
                continue
            try:
                sc = base.replace(**{param: value})
                learned.check(sc)
            except (ScenarioError, ValueError) as exc:
                print(f"skip {param}={value}: {exc}")
                continue
            d = {k: [] for k in ("cost", "latency", "energy", "similarity", "z_pol", "z_km",
                                 "miss_pol", "miss_km", "migrated_pol", "migrated_km",
                                 "busiest_pol", "busiest_km")}  # fmt: skip
            for seed in seeds:
                la, lb = _Load(sc.n_uav), _Load(sc.n_uav)
                a = run_episode(sc, pol, seed, record=True, on_slot=la)
                b = run_episode(sc, uavopt.policies.POLICIES["kmeans-high"], seed, record=True,
                                on_slot=lb)  # fmt: skip
                d["migrated_pol"].append(la.migrated())
                d["migrated_km"].append(lb.migrated())
                d["busiest_pol"].append(la.busiest())
                d["busiest_km"].append(lb.busiest())
                ta, tb = cost_terms(sc, a.summary), cost_terms(sc, b.summary)
                d["cost"].append(a.summary["cost"] - b.summary["cost"])
                for k in ("latency", "energy", "similarity"):
                    d[k].append(ta[k] - tb[k])
                d["z_pol"].append(float(a.uav_path[21:, :, 2].mean()))
                d["z_km"].append(float(b.uav_path[21:, :, 2].mean()))
                d["miss_pol"].append(a.summary["violations"])
                d["miss_km"].append(b.summary["violations"])
            if args.per_seed:
                for i, seed in enumerate(seeds):
                    rows.append({"point": f"{param}={value:g}", "seed": seed,
                                 **{k: v[i] for k, v in d.items()}})  # fmt: skip
                continue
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
