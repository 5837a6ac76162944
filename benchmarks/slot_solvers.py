"""Per-slot allocation: exact KKT (single and batched) against the reused cvxpy/Clarabel
DPP problem, on the same instances.

    python benchmarks/slot_solvers.py [--instances 200] [--scenario calibrated-v1]

Instances: paper-scale states from ``uavopt.reset`` with random valid patterns (each MT
to a random covering UAV or local, 40 % of the served tasks migrated along a link).
"KKT, batched" is the whole ``solvers.allocate`` call (coefficients from the model,
the KKT solution, C(t) from ``uavopt.evaluate_slot``); "core only" is the KKT
solution alone. Prints time per problem and the objective agreement (the
share-dependent part of C(t), ``solvers.allocation.allocation_objective``), max
relative difference.

Then the exact slot solver (``solvers.solve_slot``, branch and bound on perspective
relaxations) at M = 6, 10, 14 (N = 3) on two kinds of states: reached after 30 slots
of k-means hover from ``reset(seed)`` (so that δ_th is mostly reachable), and
``reset(seed)`` itself (random UAV positions), each split into the instances with
UAV-UAV links (migration possible, the harder case) and without. Beside it SCIP
(PySCIPOpt, the optional extra ``scip``) on the same instances and, at M = 6,
exhaustive enumeration of every pattern. Both solvers run to a relative gap of 1e-6
(``--gap``).
"""

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers import allocate, allocation_coefficients
from solvers.allocation import allocation_objective, cpu_kkt, inverse_share_kkt
from tests.test_allocation import random_pattern
from uavopt.rollout import state_after


def _best_time(fn, repeats=3):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="calibrated-v1")
    p.add_argument("--instances", type=int, default=200)
    p.add_argument("--seeds", type=int, default=20, help="exact-solver states per M and kind")
    p.add_argument(
        "--states", default="hover,random,linked", help=f"comma list of {', '.join(KINDS)}"
    )
    p.add_argument("--sizes", default="6,10,14", help="comma list of M for the exact solver")
    p.add_argument("--gap", type=float, default=1e-6)
    p.add_argument("--scip-time-limit", type=float, default=120.0)
    p.add_argument("--no-scip", action="store_true")
    p.add_argument(
        "--large", default="6,40", help="N,M of the instances beyond exact search (default 6,40)"
    )
    p.add_argument("--large-seeds", type=int, default=5, help="instances per kind there (0: skip)")
    p.add_argument("--limits", default="1,10", help="comma list of time limits [s] per slot there")
    args = p.parse_args()
    sc = uavopt.load_scenario(args.scenario)
    rng = np.random.default_rng(0)
    k = args.instances
    state = uavopt.reset(sc, rng, (k,))
    offload, migrate = random_pattern(sc, state, rng)
    one = [(state.index(i), offload[i], migrate[i]) for i in range(k)]

    allocate(sc, *one[0], method="clarabel")  # build the DPP problem once
    t_cla = _best_time(lambda: [allocate(sc, *x, method="clarabel") for x in one], 1) / k
    t_single = _best_time(lambda: [allocate(sc, *x) for x in one]) / k
    t_batch = _best_time(lambda: allocate(sc, state, offload, migrate)) / k
    coef = allocation_coefficients(sc, state, offload, migrate)

    def core():  # the KKT solution alone: no coefficients, no cost evaluation
        inverse_share_kkt(coef["a"], coef["serv"], sc.n_uav, sc.bw_uav)
        inverse_share_kkt(coef["b"], coef["src"], sc.n_uav, sc.bw_a2a)
        cpu_kkt(coef["c"] / sc.f_uav, coef["e"] * sc.f_uav**2, coef["exe"], sc.n_uav)

    t_core = _best_time(core) / k

    kkt = allocate(sc, state, offload, migrate)
    cla = allocate(sc, state, offload, migrate, method="clarabel")
    f_k = allocation_objective(coef, kkt.bw, kkt.bw_mig, kkt.cpu)
    f_c = allocation_objective(coef, cla.bw, cla.bw_mig, cla.cpu)
    some = f_c > 0  # patterns with every task local have nothing to allocate
    agree = float(np.max(np.abs(f_k - f_c)[some] / f_c[some]))
    worse = float(np.max((f_k - f_c)[some] / f_c[some]))

    print(f"scenario {sc.name}, N = {sc.n_uav}, M = {sc.n_mt}, {k} instances")
    print(f"{'method':<34}{'time/problem':>14}{'x Clarabel':>12}")
    for name, t in [
        ("cvxpy DPP + Clarabel (re-solve)", t_cla),
        ("KKT, one problem per call", t_single),
        (f"KKT, batched ({k} per call)", t_batch),
        (f"KKT core only, batched ({k})", t_core),
    ]:
        print(f"{name:<34}{t * 1e6:11.1f} us{t_cla / t:12.1f}")
    print(f"objective agreement KKT vs Clarabel: max relative difference {agree:.2e}")
    print(f"largest relative excess of KKT over Clarabel: {worse:.2e} (<= 0: never worse)")
    print()
    exact_table(args)
    if args.large_seeds:
        print()
        large_table(args)


def large_table(args) -> None:
    """Beyond exhaustive search (N = 6, M = 40 by default): what ``solve_slot``
    returns within each time limit, a feasible decision's C(t), the certified bound
    and the relative gap between them, on hover and random states."""
    from solvers.slot import solve_slot

    n, m = (int(v) for v in args.large.split(","))
    sc = uavopt.load_scenario(args.scenario, n_uav=n, n_mt=m)
    limits = [float(v) for v in args.limits.split(",")]
    print(f"solve_slot at N = {n}, M = {m}: the relative gap (C - bound) / |C| per time limit")
    print(f"{'states':>7} {'n':>3} " + " ".join(f"{f'gap {t:g} s':>22}" for t in limits))
    for kind in ("hover", "random"):
        gaps: dict[float, list[float]] = {t: [] for t in limits}
        states = _states(sc, kind, args.large_seeds)
        for state in states:
            for t in limits:
                sol = solve_slot(sc, state, time_limit=t)
                if sol.status in ("feasible", "optimal"):
                    gaps[t].append(sol.gap)
        cells = []
        for t in limits:
            g = gaps[t]
            cells.append(f"{np.median(g):9.2%} (max {max(g):6.2%})" if g else f"{'-':>22}")
        print(f"{kind:>7} {len(gaps[limits[0]]):>3} " + " ".join(f"{c:>22}" for c in cells))
    print(
        "n: instances where δ_th is reachable (a feasible decision was returned); median "
        "and max gap over them"
    )


#: the kinds of slot state the exact-solver table draws (``--states``)
KINDS = ("hover", "random", "clustered", "linked")


def cluster_state(sc, seed: int, half_width: float, mt_radius: float = 350.0):
    """``reset(seed)`` with the UAVs moved into a square of ``half_width`` [m] around
    a random point (random altitudes) and the MTs into a disk of ``mt_radius``
    around it, so that the UAVs share their MTs: the crowded slots where the
    options of migration multiply."""
    rng = np.random.default_rng(seed)
    st = uavopt.reset(sc, rng)
    c = rng.uniform(mt_radius, sc.area_side - mt_radius, 2)
    xy = np.clip(c + rng.uniform(-half_width, half_width, (sc.n_uav, 2)), 0, sc.area_side)
    uav = np.c_[xy, rng.uniform(sc.z_min, sc.z_max, sc.n_uav)]
    ang = rng.uniform(0, 2 * np.pi, sc.n_mt)
    r = mt_radius * np.sqrt(rng.uniform(size=sc.n_mt))
    mt = st.mt_pos.copy()
    mt[:, :2] = np.clip(c + r[:, None] * np.c_[np.cos(ang), np.sin(ang)], 0, sc.area_side)
    return replace(st, uav_pos=uav, mt_pos=mt)


def _states(sc, kind: str, seeds: int) -> list:
    """``seeds`` slot states of one kind: ``"hover"`` (30 slots of k-means hover from
    ``reset(seed)``, δ_th mostly reachable), ``"random"`` (``reset(seed)`` itself:
    UAVs anywhere in the area, often close enough for UAV-UAV links), ``"clustered"``
    (:func:`cluster_state`, UAVs within ±200 m) or ``"linked"`` (within ±150 m: every
    pair linked at R_U2U = 500 m, six links for N = 3)."""
    if kind not in KINDS:
        raise SystemExit(f"slot_solvers: unknown state kind {kind!r}; choose among {KINDS}")
    if kind == "hover":
        return [state_after(sc, uavopt.policies.kmeans_hover, seed, 30) for seed in range(seeds)]
    if kind in ("clustered", "linked"):
        half = 200.0 if kind == "clustered" else 150.0
        return [cluster_state(sc, seed, half) for seed in range(seeds)]
    return [uavopt.reset(sc, np.random.default_rng(seed)) for seed in range(seeds)]


def exact_table(args) -> None:
    from solvers.slot import enumerate_slot, solve_slot
    from uavopt.channel import channel_state

    scip = None
    if not args.no_scip:
        try:
            from solvers.scip import solve_slot_scip as scip
        except ImportError:
            print("(PySCIPOpt not installed: pip install -e '.[scip]'; SCIP columns skipped)")
    head = (
        f"{'M':>3} {'states':>6} {'links':>5} {'n':>3} {'feas':>4} {'exact median':>13} "
        f"{'p90':>8} {'worst':>8} {'CPU median':>10} {'p90':>7} {'max gap':>8} "
        f"{'nodes med':>9} {'SCIP median':>12} "
        f"{'x SCIP':>7} {'diff min':>10} {'diff max':>10}"
    )
    print(head)
    for m in [int(v) for v in args.sizes.split(",") if v]:  # "" skips the exact table
        sc = uavopt.load_scenario(args.scenario, n_mt=m)
        for kind in args.states.split(","):
            states = _states(sc, kind, args.seeds)
            solve_slot(sc, states[0], gap=args.gap)  # warm-up: imports, first calls
            groups: dict[bool, list] = {True: [], False: []}
            for state in states:
                links = bool(channel_state(sc, state.uav_pos, state.mt_pos).links.any())
                groups[links].append(state)
            for links in (True, False):
                row = (m, kind, links, groups[links])
                _exact_row(args, sc, *row, scip, enumerate_slot, solve_slot)
    print(
        "links: whether any UAV-UAV link exists (migration possible). Times (wall, and the\n"
        "process's CPU time, which other jobs on the machine do not inflate) and nodes over\n"
        "the instances where δ_th is reachable (feas); diff: (exact - reference) / |reference|\n"
        "of the cost, the reference SCIP (M > 6) or enumeration (M = 6); below 0 where SCIP\n"
        "stopped at its limit with a dearer decision, never above 0 by more than the gap"
    )


def _exact_row(args, sc, m, kind, links, states, scip, enumerate_slot, solve_slot) -> None:
    label = f"{m:>3} {kind:>6} {'yes' if links else 'no':>5} {len(states):>3}"
    times, cpu, gaps, nodes, s_times, diffs = [], [], [], [], [], []
    for state in states:
        start = time.process_time()
        sol = solve_slot(sc, state, gap=args.gap)
        spent = time.process_time() - start
        if sol.status == "infeasible":
            continue
        times.append(sol.time)
        cpu.append(spent)
        gaps.append(sol.gap)
        nodes.append(sol.nodes)
        ref = None
        if scip is not None:
            r = scip(sc, state, gap=args.gap, time_limit=args.scip_time_limit)
            s_times.append(r.time)
            ref = r.cost
        if m <= 6:
            ref, _dec, _count = enumerate_slot(sc, state)
        if ref is not None:  # > 0: the exact solver's cost above the reference's
            diffs.append((sol.cost - ref) / abs(ref))
    if not times:
        print(f"{label} {0:>4}  (no instance reaches δ_th)")
        return
    ratio = np.median(s_times) / np.median(times) if s_times else np.nan
    print(
        f"{label} {len(times):>4} {np.median(times) * 1e3:10.1f} ms "
        f"{np.percentile(times, 90):7.2f}s {max(times):7.2f}s "
        f"{np.median(cpu) * 1e3:7.1f} ms {np.percentile(cpu, 90):6.2f}s {max(gaps):8.1e} "
        f"{np.median(nodes):9.0f} "
        + (
            f"{np.median(s_times) * 1e3:9.1f} ms {ratio:7.1f} "
            if s_times
            else f"{'-':>12} {'-':>7} "
        )
        + (f"{min(diffs):10.1e} {max(diffs):10.1e}" if diffs else f"{'-':>10} {'-':>10}")
    )


if __name__ == "__main__":
    main()
