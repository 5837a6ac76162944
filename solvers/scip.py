"""The slot problem as a MINLP for SCIP (optional extra ``scip``: PySCIPOpt).

An independent formulation of the problem :func:`solvers.solve_slot` solves, used to
cross-check it: binary options y, pool shares as fractions, and epigraph variables
for the inverse terms (t · x ≥ a · I, which on binary I is t ≥ a / x). The
coefficients are those of :func:`solvers.slot.slot_options` (the model's terms); the
returned cost is C(t) of SCIP's pattern completed by :func:`solvers.allocate` and
evaluated by :func:`uavopt.evaluate_slot`.
"""

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavopt import Scenario, State
from uavopt.policies import hover

from .allocation import allocate
from .result import Status
from .slot import flight_energy_term, slot_options

__all__ = ["ScipResult", "solve_slot_scip"]


@dataclass(frozen=True)
class ScipResult:
    """SCIP's answer: ``cost`` (C(t) of its pattern, exact shares), ``objective`` and
    ``bound`` (SCIP's primal and dual values, in C(t) units; the bound is SCIP's,
    not certified like :func:`solvers.solve_slot`'s), ``gap``, ``status`` (a
    :class:`solvers.result.Status`: ``optimal`` where SCIP closed the requested
    gap, ``infeasible``, ``feasible`` when it stopped otherwise with a solution,
    ``limit`` without), ``nodes``, ``time`` [s], the
    pattern ``offload``, ``migrate`` ``(M,)`` and SCIP's own status string
    ``scip_status``."""

    cost: float
    objective: float
    bound: float
    gap: float
    status: Status
    nodes: int
    time: float
    offload: np.ndarray
    migrate: np.ndarray
    scip_status: str = ""


def _status(scip_status: str, solutions: int) -> Status:
    if scip_status in ("optimal", "gaplimit") and solutions:  # gaplimit: the requested gap
        return Status.OPTIMAL
    if scip_status == "infeasible":
        return Status.INFEASIBLE
    return Status.FEASIBLE if solutions else Status.LIMIT


def solve_slot_scip(
    sc: Scenario, state: State, gap: float = 1e-6, time_limit: float | None = None
) -> ScipResult:
    """Solve one slot (hover flight) with SCIP to a relative ``gap``."""
    from pyscipopt import Model, quicksum

    start = time.perf_counter()
    opts = slot_options(sc, state)
    n, m = sc.n_uav, sc.n_mt
    scale = 1.0 / max(
        float(np.max(np.abs(getattr(opts, k)))) for k in ("a", "b", "c", "e", "lin_loc", "lin_off")
    )
    model = Model("uavopt-slot")
    model.hideOutput()
    model.setParam("limits/gap", gap)
    model.setParam("numerics/feastol", 1e-9)
    if time_limit is not None:
        model.setParam("limits/time", time_limit)
    y: dict[tuple[int, int, int], Any] = {}
    y_loc = [model.addVar(vtype="B", name=f"loc{i}") for i in range(m)]
    for i, s, k in zip(*np.nonzero(opts.allowed), strict=True):
        y[i, s, k] = model.addVar(vtype="B", name=f"y{i}_{s}_{k}")
    x = {(i, s): model.addVar(lb=0, ub=1, name=f"x{i}_{s}") for i in range(m) for s in range(n)}
    z = {(i, s): model.addVar(lb=0, ub=1, name=f"z{i}_{s}") for i in range(m) for s in range(n)}
    f = {(i, k): model.addVar(lb=0, ub=1, name=f"f{i}_{k}") for i in range(m) for k in range(n)}
    obj = []
    for i in range(m):
        model.addCons(y_loc[i] + quicksum(v for (j, _s, _k), v in y.items() if j == i) == 1)
        obj.append(scale * opts.lin_loc[i] * y_loc[i])
        for s in range(n):
            served = [y[i, s, k] for k in range(n) if (i, s, k) in y]
            if not served:
                model.addCons(x[i, s] == 0)
                model.addCons(z[i, s] == 0)
                continue
            big_i = quicksum(served)
            obj.append(scale * opts.lin_off[i, s] * big_i)
            t = model.addVar(lb=0, name=f"tu{i}_{s}")
            model.addCons(t * x[i, s] >= scale * opts.a[i, s] * big_i)
            model.addCons(x[i, s] <= big_i)
            obj.append(t)
            mig = [(k, y[i, s, k]) for k in range(n) if k != s and (i, s, k) in y]
            if mig:
                tm = model.addVar(lb=0, name=f"tm{i}_{s}")
                model.addCons(tm * z[i, s] >= quicksum(scale * opts.b[i, s, k] * v for k, v in mig))
                model.addCons(z[i, s] <= quicksum(v for _k, v in mig))
                obj.append(tm)
            else:
                model.addCons(z[i, s] == 0)
        for k in range(n):
            execd = [y[i, s, k] for s in range(n) if (i, s, k) in y]
            if not execd:
                model.addCons(f[i, k] == 0)
                continue
            big_e = quicksum(execd)
            tc = model.addVar(lb=0, name=f"tc{i}_{k}")
            model.addCons(tc * f[i, k] >= scale * opts.c[i] * big_e)
            model.addCons(f[i, k] <= big_e)
            te = model.addVar(lb=0, name=f"te{i}_{k}")
            model.addCons(te >= scale * opts.e[i] * f[i, k] * f[i, k])
            obj += [tc, te]
    for s in range(n):
        model.addCons(quicksum(x[i, s] for i in range(m)) <= 1)
        model.addCons(quicksum(z[i, s] for i in range(m)) <= 1)
        model.addCons(quicksum(f[i, s] for i in range(m)) <= 1)
    model.addCons(quicksum(opts.delta[i, s] * v for (i, s, _k), v in y.items()) >= m * sc.delta_th)
    objective = model.addVar(lb=None, name="objective")
    model.addCons(objective == quicksum(obj))
    model.setObjective(objective, "minimize")
    model.optimize()
    status = model.getStatus()
    const = flight_energy_term(sc, hover(sc, state))
    if model.getNSols() == 0:
        nan = float("nan")
        empty = np.full(m, -1)
        return ScipResult(nan, nan, nan, nan, _status(status, 0), model.getNNodes(),
                          time.perf_counter() - start, empty, empty, status)  # fmt: skip
    sol = model.getBestSol()
    offload = np.full(m, -1, dtype=np.int64)
    migrate = np.full(m, -1, dtype=np.int64)
    for (i, s, k), v in y.items():
        if model.getSolVal(sol, v) > 0.5:
            offload[i] = s
            migrate[i] = -1 if k == s else k
    cost = float(allocate(sc, state, offload, migrate).cost)
    objective_v = model.getObjVal() / scale + const
    bound = model.getDualbound() / scale + const
    return ScipResult(
        cost=cost,
        objective=objective_v,
        bound=bound,
        gap=float(model.getGap()),
        status=_status(status, model.getNSols()),
        nodes=int(model.getNNodes()),
        time=time.perf_counter() - start,
        offload=offload,
        migrate=migrate,
        scip_status=status,
    )
