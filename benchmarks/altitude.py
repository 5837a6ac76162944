"""k-means hover at other altitudes (RESULTS.md §12): the heuristic's own decisions, and
its flight completed slot by slot by ``solvers.solve_slot`` (as MPC completes its
plan), with the UAVs at altitude z instead of z_min; and the channel along k-means'
own path lifted to each z (LoS probability, median uplink SINR, best-link similarity).

    python benchmarks/altitude.py --z 60,90,120 --seeds 1000-1002 --completion greedy
    python benchmarks/altitude.py --z 60,120 --seeds 0-4 --completion exact
    python benchmarks/altitude.py --seeds 0,3 --completion none --policies han-matd3-calibrated-v1

``--policies`` (learned policies, shipped names or ``best.pt`` paths): the altitudes
each flies on the seeds, after the first 20 slots (the climb or descent from the
initial positions).

The Σ C column is the episode's Σ C(t); the share of it that each term carries is
printed beside the z_min row's difference (latency a·L, energy b·E, similarity c·δ,
:func:`uavopt.rollout.cost_terms`).
"""

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers.config import PlannerConfig
from solvers.planner import complete
from uavopt.channel import channel_state
from uavopt.io import parse_seeds
from uavopt.rollout import cost_terms, run_episode, summarize
from uavopt.semantic import abg_similarity

COLS = ("return", "cost", "latency", "energy", "similarity", "sem_ok", "violations")


def kmeans_target(sc: uavopt.Scenario, z: float, _t: int, state: uavopt.State) -> np.ndarray:
    """k-means hover's target at altitude ``z`` [m], as ``complete``'s ``targets``."""
    return uavopt.policies.kmeans_target(sc, state, z)


def mean_row(rows: list[dict[str, float]]) -> dict[str, float]:
    return {c: float(np.mean([r[c] for r in rows])) for c in COLS}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="calibrated-v1")
    p.add_argument("--z", default="60,90,120", help="altitudes [m], comma separated")
    p.add_argument("--seeds", default="1000-1002")
    p.add_argument("--completion", default="greedy", choices=("greedy", "exact", "none"),
                   help="none: the heuristic's own decisions only")  # fmt: skip
    p.add_argument("--policies", default="", help="learned policies whose altitudes to print")
    args = p.parse_args()
    sc = uavopt.load_scenario(args.scenario)
    seeds = parse_seeds(args.seeds)
    zs = [float(z) for z in args.z.split(",")]
    for z in zs:
        if not sc.z_min <= z <= sc.z_max:
            sys.exit(f"--z: {z} m is outside [z_min, z_max] = [{sc.z_min}, {sc.z_max}]")
    print(f"{args.scenario}, seeds {args.seeds}, {sc.horizon} slots; means over seeds")
    print("\n| z [m] | decisions | " + " | ".join(COLS) + " | wall [s] |")
    print("|---" * (len(COLS) + 3) + "|")
    kinds = ["own"] + ([] if args.completion == "none" else [args.completion])
    base: dict[str, dict[str, float]] = {}
    for kind in kinds:
        for z in zs:
            t0 = time.perf_counter()
            if kind == "own":
                pol = partial(uavopt.policies.kmeans_hover, altitude=z)
                rows = [run_episode(sc, pol, s).summary for s in seeds]
            else:
                cfg = PlannerConfig(completion=kind)
                f = partial(kmeans_target, sc, z)
                rows = [summarize(sc, complete(sc, s, f, sc.horizon, cfg)[0]) for s in seeds]
            m = mean_row(rows)
            base.setdefault(kind, m)
            cells = " | ".join(f"{m[k]:.4f}" for k in COLS)
            print(f"| {z:g} | {kind} | {cells} | {time.perf_counter() - t0:.0f} |", flush=True)
        ref, last = cost_terms(sc, base[kind]), cost_terms(sc, m)
        parts = {k: last[k] - ref[k] for k in ref}
        print(f"\n{kind}: Σ C at z = {zs[-1]:g} minus z = {zs[0]:g}: "
              f"{m['cost'] - base[kind]['cost']:+.4f}, of which "
              + ", ".join(f"{k} {v:+.4f}" for k, v in parts.items()) + "\n")  # fmt: skip
    ep = run_episode(sc, uavopt.policies.kmeans_hover, seeds[0], record=True)
    uav, mt = ep.uav_path[1:], ep.mt_path[1:]
    print(f"k-means hover's path on seed {seeds[0]}, lifted to z:")
    print("\n| z [m] | LoS probability | median uplink SINR [dB] | best-link similarity |")
    print("|---|---|---|---|")
    for z in zs:
        lifted = uav.copy()
        lifted[..., 2] = z
        ch = channel_state(sc, lifted, mt)
        best = np.where(ch.cover, abg_similarity(sc, ch.sinr), 0.0).max(axis=-2).mean()
        sinr_db = 10 * np.log10(np.median(ch.sinr[ch.cover]))
        print(f"| {z:g} | {ch.plos.mean():.3f} | {sinr_db:.2f} | {best:.4f} |")
    names = [n for n in args.policies.split(",") if n]
    if names:
        import torch

        from rl.policy import load_policy

        torch.set_num_threads(1)
        print("\n| policy | seed | return | altitude after slot 20: mean, min, max [m] |")
        print("|---|---|---|---|")
    for name in names:
        pol = load_policy(name)
        for s in seeds:
            pol.reset()
            run = run_episode(sc, pol, s, record=True)
            z = run.uav_path[21:, :, 2]
            print(f"| {name} | {s} | {run.summary['return']:.2f} | "
                  f"{z.mean():.1f}, {z.min():.1f}, {z.max():.1f} |")  # fmt: skip


if __name__ == "__main__":
    main()
