"""Where MPC's edge over k-means at z_max comes from: a one-step placement search.

    python benchmarks/placement_climb.py --seeds 0-4 --completion exact

MPC (two starts, exact completion) beats ``kmeans-high``'s flight with the same exact
completion by Σ C -0.60 on calibrated-v1's test seeds 0-4 (RESULTS.md §12). This
script asks whether that edge is the UAVs' placement, reachable by a local search
over the next slot's positions, rather than MPC's horizon or its energy-saving speed.

The climb: each slot, every UAV's next position starts at its step towards its
k-means centroid at z_max; then, twice over the UAVs in turn, UAV n's next position
is the best of 25 candidates (stay, or 12 headings at v_max·dt and at half of it,
climbing towards z_max), scored by the greedy decision's C(t) (best-SINR offloading,
equal shares) at the candidate positions with this slot's MTs and tasks. Offloading
is best-SINR with equal shares (``--completion greedy``) or the exact slot solver on
the climb's path (``exact``, :func:`solvers.planner.complete`, as MPC's). It is a
diagnostic, not a registered heuristic: it is myopic (one slot ahead) and scores the
next slot with this slot's tasks.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import uavopt  # noqa: E402
from solvers.config import PlannerConfig  # noqa: E402
from solvers.planner import complete  # noqa: E402
from uavopt import policies  # noqa: E402
from uavopt.io import parse_seeds  # noqa: E402
from uavopt.rollout import cost_terms, run_episode, summarize  # noqa: E402
from uavopt.slot import evaluate_slot  # noqa: E402

HEADINGS = np.linspace(-np.pi, np.pi, 12, endpoint=False)
COLS = ("return", "cost", "latency", "energy", "similarity", "violations")


def greedy_cost(sc: uavopt.Scenario, state: uavopt.State, cand: np.ndarray) -> np.ndarray:
    """``(K,)`` C(t) of the greedy decision with the UAVs at ``cand (K, N, 3)`` [m]."""
    st = state.tile((cand.shape[0],)).replace(uav_pos=cand)
    return np.asarray(evaluate_slot(sc, st, policies.greedy(sc, st)).cost)


def climb_target(sc: uavopt.Scenario, state: uavopt.State, sweeps: int = 2) -> np.ndarray:
    """``(N, 3)`` [m] the climb's next UAV positions (see the module doc)."""
    uav = np.asarray(state.uav_pos, float)
    step = sc.v_max * sc.dt
    delta = policies.kmeans_target(sc, state, sc.z_max) - uav
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    nxt = uav + delta * np.minimum(1.0, step / np.maximum(dist, 1e-9))
    ring = np.stack([np.cos(HEADINGS), np.sin(HEADINGS)], -1)
    offsets = np.concatenate([np.zeros((1, 2)), ring * step, ring * step / 2])
    for _ in range(sweeps):
        for n in range(sc.n_uav):
            cand = np.repeat(nxt[None], len(offsets) + 1, axis=0)  # the last: unchanged
            cand[:-1, n, :2] = np.clip(uav[n, :2] + offsets, 0.0, sc.area_side)
            cand[:-1, n, 2] = min(uav[n, 2] + step, sc.z_max)
            nxt = cand[int(np.argmin(greedy_cost(sc, state, cand)))]
    return nxt


def climb(sc: uavopt.Scenario, state: uavopt.State) -> uavopt.Decision:
    """Best-SINR offloading, equal shares, flying to :func:`climb_target`."""
    fl = policies.fly_towards(sc, state.uav_pos, climb_target(sc, state))
    return policies.greedy(sc, state).replace(speed=fl.speed, heading=fl.heading, pitch=fl.pitch)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="calibrated-v1")
    p.add_argument("--seeds", default="0-4")
    p.add_argument("--completion", default="greedy", choices=("greedy", "exact"))
    args = p.parse_args()
    sc = uavopt.load_scenario(args.scenario)
    seeds = parse_seeds(args.seeds)
    print(f"{args.scenario}, {sc.horizon} slots, {args.completion} completion")
    print("\n| flight | seed | " + " | ".join(COLS) + " | wall [s] |")
    print("|---" * (len(COLS) + 3) + "|")

    def high(_t: int, st: uavopt.State) -> np.ndarray:
        return policies.kmeans_target(sc, st, sc.z_max)

    # each flight as a policy and as complete()'s target(t, state)
    flights = {
        "kmeans-high": (policies.kmeans_high, high),
        "climb": (climb, lambda _t, st: climb_target(sc, st)),
    }
    cfg = PlannerConfig(completion="exact")
    means = {}
    for name, (pol, target) in flights.items():
        rows = []
        for s in seeds:
            t0 = time.perf_counter()
            if args.completion == "greedy":
                r = run_episode(sc, pol, s).summary
            else:
                r = summarize(sc, complete(sc, s, target, sc.horizon, cfg)[0])
            rows.append(r)
            cells = " | ".join(f"{r[k]:.4f}" for k in COLS)
            print(f"| {name} | {s} | {cells} | {time.perf_counter() - t0:.0f} |", flush=True)
        means[name] = {k: float(np.mean([r[k] for r in rows])) for k in COLS}
    ref, new = means["kmeans-high"], means["climb"]
    ref_terms, new_terms = cost_terms(sc, ref), cost_terms(sc, new)
    parts = {k: new_terms[k] - ref_terms[k] for k in ref_terms}
    print(f"\nmeans: kmeans-high return {ref['return']:.3f}, Σ C {ref['cost']:.3f}; climb "
          f"return {new['return']:.3f}, Σ C {new['cost']:.3f}; Σ C climb minus kmeans-high "
          f"{new['cost'] - ref['cost']:+.4f}, of which "
          + ", ".join(f"{k} {v:+.4f}" for k, v in parts.items()))  # fmt: skip


if __name__ == "__main__":
    main()
