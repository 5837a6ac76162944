"""Where a policy can gain over the k-means hover heuristic: its per-slot decisions.

    python benchmarks/kmeans_headroom.py [--seeds 0-4] [--gap 1e-4]

On calibrated-v1 (the scenario's horizon, test seeds), three policies that all fly
k-means' hover flight (:func:`uavopt.policies.kmeans_hover`):

- ``k-means``: the heuristic itself (best-SINR offloading, no migration, equal shares);
- ``k-means + KKT shares``: its offloading, with the exact bandwidth and CPU shares of
  that offloading (:func:`solvers.allocate`);
- ``k-means flight + exact slot``: the exact per-slot optimum of offloading, migration
  and shares at that flight (:func:`solvers.solve_slot`, relative gap ``--gap``; the
  cheapest decision where δ_th cannot be reached). It is greedy in time (each slot's
  C(t) alone), so it is a reference, not a bound.

Per row: the return (mean over seeds), the mean per-MT latency [s], the penalty, the
share of tasks migrated, the share offloaded to a UAV other than the MT's best-SINR one,
and the standard deviation over UAVs of the number of tasks each executes (load
imbalance). The difference between the rows says how much of the return above k-means
lies in the shares and how much in the offloading and migration pattern.
"""

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from solvers import allocate, solve_slot  # noqa: E402
from uavopt import policies  # noqa: E402
from uavopt.io import parse_seeds  # noqa: E402
from uavopt.rollout import run_episode  # noqa: E402


def _kmeans(sc, st, gap):
    return policies.kmeans_hover(sc, st)


def _kkt(sc, st, gap):
    d = policies.kmeans_hover(sc, st)
    a = allocate(sc, st, d.offload, d.migrate).decision
    return dataclasses.replace(d, bw=a.bw, bw_mig=a.bw_mig, cpu=a.cpu)


def _exact(sc, st, gap):
    d = policies.kmeans_hover(sc, st)
    return solve_slot(sc, st, flight=(d.speed, d.heading, d.pitch), gap=gap).decision


ROWS = {
    "k-means": _kmeans,
    "k-means + KKT shares": _kkt,
    "k-means flight + exact slot": _exact,
}


def _row(sc, act, seeds, gap):
    """Per-episode return, latency, penalty and per-slot migrated share, off-best-link
    share and load spread of one policy of :data:`ROWS` over ``seeds``."""
    mig, other, spread = [], [], []

    def pattern(t, st, d, m, nxt):
        served = d.offload >= 0
        best = policies.best_sinr_offload(sc, st)
        mig.append(float((d.migrate >= 0).mean()))
        other.append(float((served & (d.offload != best)).mean()))
        executor = np.where(d.migrate >= 0, d.migrate, d.offload)[served]
        spread.append(float(np.bincount(executor, minlength=sc.n_uav).std()))

    def policy(sc, st):
        return act(sc, st, gap)

    eps = [run_episode(sc, policy, seed, on_slot=pattern).summary for seed in seeds]
    ret, lat, pen = ([e[k] for e in eps] for k in ("return", "latency", "penalty"))
    return ret, lat, pen, mig, other, spread


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--gap", type=float, default=1e-4, help="solve_slot's relative gap")
    args = p.parse_args()
    sc = uavopt.load_scenario("calibrated-v1")
    seeds = parse_seeds(args.seeds)
    print(f"calibrated-v1, seeds {args.seeds}, solve_slot gap {args.gap:g}")
    print("| policy | return | latency [s] | penalty | migrated | not best link | load std "
          "| wall [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, act in ROWS.items():
        t0 = time.perf_counter()
        ret, lat, pen, mig, other, spread = _row(sc, act, seeds, args.gap)
        print(
            f"| {name} | {np.mean(ret):.2f} | {np.mean(lat):.3f} | {np.mean(pen):.1f} | "
            f"{np.mean(mig):.3f} | {np.mean(other):.3f} | {np.mean(spread):.2f} | "
            f"{time.perf_counter() - t0:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
