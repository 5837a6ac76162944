"""Per-slot allocation: exact KKT (single and batched) against the reused cvxpy/Clarabel
DPP problem, on the same instances.

    python benchmarks/slot_solvers.py [--instances 200] [--scenario calibrated-v1]

Instances: paper-scale states from ``uavopt.reset`` with random valid patterns (each MT
to a random covering UAV or local, 40 % of the served tasks migrated along a link).
"KKT, batched" is the whole ``solvers.allocate`` call (coefficients from the model,
the KKT solution, C(t) from ``uavopt.evaluate_slot``); "core only" is the KKT
solution alone. Prints time per problem and the objective agreement (the
share-dependent part of C(t), ``solvers.allocation.allocation_objective``), max
relative difference. The exact slot
solver (branch and bound) is not built yet; its rows will join this table.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import uavopt
from solvers import allocate, allocation_coefficients
from solvers.allocation import allocation_objective, cpu_kkt, inverse_share_kkt
from tests.test_allocation import random_pattern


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


if __name__ == "__main__":
    main()
