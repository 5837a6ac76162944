"""The planning NLP of :mod:`solvers.planner`: one window of H slots in CasADi/IPOPT.

:func:`window_nlp` builds the program the planners share (UAV positions q(t), relaxed
offloading I(t) ∈ [0, 1] and a semantic slack s(t) ≥ 0, the shares in closed form,
:func:`solvers.casadi_model.planner_slot_cost`; the formulation is written out in
:mod:`solvers.planner`'s docstring), once per (scenario, H, config);
:func:`solve_window` solves it for one window's parameters and warm start. The
drivers (the clairvoyant :func:`solvers.plan`, the causal :func:`solvers.mpc`, the
completion) stay in :mod:`solvers.planner`.

Interrupts: CasADi checks for Ctrl-C between IPOPT's iterations and, when the signal
handler raises :class:`KeyboardInterrupt`, makes IPOPT return (status
``NonIpopt_Exception_Thrown`` or ``User_Requested_Stop``) and drops the exception.
:func:`solve_window` records what the handler raised during the solve and raises it
again once IPOPT has returned, so that an interrupted solve never becomes a plan.
Every other ending is labelled (:func:`ipopt_outcome`).

Determinism: IPOPT's options here hold no clock (no ``max_cpu_time`` /
``max_wall_time``: only the iteration cap ``max_iter``) and no warm start carried
between solves, so a window's plan depends on its inputs alone, not on the machine's
load or on which solves the process ran before (tested).
"""

import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from uavopt import Scenario

from . import casadi_model as cm
from .config import PlannerConfig
from .result import Status

__all__ = [
    "IPOPT_LIMITS",
    "IPOPT_SOLVED",
    "WindowPlan",
    "ipopt_outcome",
    "reraised_interrupts",
    "solve_window",
    "window_nlp",
]

#: IPOPT's return statuses of a solve that ended at a point it stands by (a local
#: optimum to ``tol``, to ``acceptable_tol``, or a feasible point where asked for one)
IPOPT_SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Feasible_Point_Found")
#: IPOPT's return statuses of a solve stopped by a limit (the iterate is returned)
IPOPT_LIMITS = ("Maximum_Iterations_Exceeded", "Maximum_CpuTime_Exceeded",
                "Maximum_WallTime_Exceeded")  # fmt: skip


def ipopt_outcome(return_status: str) -> Status:
    """What an IPOPT ``return_status`` means for the plan: ``feasible`` (one of
    :data:`IPOPT_SOLVED`: a local solution, nothing certified), ``limit`` (one of
    :data:`IPOPT_LIMITS`) or ``failed`` (any other: restoration failure, infeasibility
    detected, invalid numbers, an exception, a stop requested without a Ctrl-C)."""
    if return_status in IPOPT_SOLVED:
        return Status.FEASIBLE
    if return_status in IPOPT_LIMITS:
        return Status.LIMIT
    return Status.FAILED


@contextmanager
def reraised_interrupts() -> Iterator[list[BaseException]]:
    """Record what the SIGINT handler raises inside the block (a list, filled on a
    Ctrl-C), so that it can be raised again after a call that swallows it (CasADi's
    IPOPT interface). The handler in place is still the one that runs (under SIG_DFL
    the signal is sent again with it, ending the process; under SIG_IGN nothing
    happens). Off the main thread (where no Python signal handler runs) and under a
    handler not installed from Python the block runs as it is."""
    raised: list[BaseException] = []
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.getsignal(signal.SIGINT)
    if previous is None:  # off the main thread, or a handler not set from Python
        yield raised
        return

    def handler(signum: int, frame: Any) -> None:
        try:
            if callable(previous):
                previous(signum, frame)
            elif previous == signal.SIG_DFL:
                signal.signal(signal.SIGINT, signal.SIG_DFL)
                os.kill(os.getpid(), signal.SIGINT)
        except BaseException as exc:
            raised.append(exc)
            raise

    signal.signal(signal.SIGINT, handler)
    try:
        yield raised
    finally:
        signal.signal(signal.SIGINT, previous)


@dataclass(frozen=True)
class _NLP:
    solver: Any
    n_q: int
    n_i: int
    horizon: int
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    slot_fn: Any  # (q, q_next, I, mt, u) -> cost, similarity, uav energy (N,)


@lru_cache(maxsize=8)
def window_nlp(sc: Scenario, horizon: int, config: PlannerConfig) -> _NLP:
    """The planning NLP over ``horizon`` slots, built once per (scenario, H, config).

    Decision vector: q(0 … H) column-major ``(N, 3)`` per slot (q(0) fixed by its
    bounds), I(0 … H-1) column-major ``(N, M)``, s(0 … H-1). Parameters: q(0),
    MT positions ``(M, 3)`` and tasks ``(M,)`` per slot, a weight per slot (0 past
    the episode's end), the remaining battery ``(N,)``.
    """
    n, m, h = sc.n_uav, sc.n_mt, horizon
    q = ca.SX.sym("q", 3 * n)
    q_next = ca.SX.sym("q_next", 3 * n)
    serve = ca.SX.sym("I", n * m)
    slack = ca.SX.sym("s")
    mt = ca.SX.sym("mt", 3 * m)
    u = ca.SX.sym("u", m)
    w = ca.SX.sym("w")
    Q, Qn = ca.reshape(q, n, 3), ca.reshape(q_next, n, 3)
    S = ca.reshape(serve, n, m)
    step = Qn - Q
    speed2 = ca.sum2(step * step) / sc.dt**2
    r = cm.planner_slot_cost(
        sc,
        Q,
        ca.reshape(mt, m, 3),
        u,
        S,
        speed2,
        speed_eps=config.speed_eps,
        horiz_eps=config.horiz_eps,
    )
    sep = []
    for a in range(n):
        for b in range(a + 1, n):
            diff = Qn[a, :] - Qn[b, :]
            sep.append(ca.dot(diff, diff))
    d2 = r["d"] ** 2
    sep_min = sc.d_min + config.separation_margin
    g = ca.vertcat(
        speed2 / sc.v_max**2,  # ≤ 1: speed ≤ v_max
        *[s2 / sep_min**2 for s2 in sep],  # ≥ 1: separation ≥ d_min + margin
        ca.reshape(S * (d2 / sc.r_u2m**2 - 1.0), n * m, 1),  # ≤ 0 (coverage)
        ca.transpose(ca.sum1(S)),  # ≤ 1 (one server)
        r["similarity"] + slack,  # ≥ δ_th
    )
    obj = w * r["cost"] + config.slack_weight * slack  # slack costs past the end too
    slot = ca.Function("slot", [q, q_next, serve, slack, mt, u, w], [obj, g, r["uav_energy"]])
    report = ca.Function(
        "report", [q, q_next, serve, mt, u], [r["cost"], r["similarity"], r["uav_energy"]]
    )
    mapped = slot.map(h)

    nq, ni = 3 * n * (h + 1), n * m * h
    x = ca.SX.sym("x", nq + ni + h)
    Qall = config.position_scale * ca.reshape(x[:nq], 3 * n, h + 1)
    Iall = ca.reshape(x[nq : nq + ni], n * m, h)
    Sall = ca.transpose(x[nq + ni :])
    p_mt = ca.SX.sym("p_mt", 3 * m, h)
    p_u = ca.SX.sym("p_u", m, h)
    p_w = ca.SX.sym("p_w", 1, h)
    p_batt = ca.SX.sym("p_batt", n)
    objs, gs, energy = mapped(Qall[:, :h], Qall[:, 1:], Iall, Sall, p_mt, p_u, p_w)
    used = ca.sum2(energy * ca.repmat(p_w, n, 1))
    g_all = ca.vertcat(ca.reshape(gs, -1, 1), (used - p_batt) / sc.e_batt)  # ≤ 0
    p = ca.vertcat(ca.reshape(p_mt, -1, 1), ca.reshape(p_u, -1, 1), ca.transpose(p_w), p_batt)
    opts = {
        "expand": True,
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.linear_solver": config.linear_solver,
        "ipopt.max_iter": config.max_iter,
        "ipopt.tol": config.tol,
        "ipopt.acceptable_tol": 100 * config.tol,
        "ipopt.acceptable_iter": config.acceptable_iter,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.obj_scaling_factor": config.objective_scale,
    }
    solver = ca.nlpsol("planner", "ipopt", {"x": x, "f": ca.sum2(objs), "g": g_all, "p": p}, opts)

    lo = np.array([0.0, 0.0, sc.z_min]).repeat(n)
    hi = np.array([sc.area_side, sc.area_side, sc.z_max]).repeat(n)
    s = config.position_scale
    lbx = np.concatenate([np.tile(lo / s, h + 1), np.zeros(ni + h)])
    ubx = np.concatenate([np.tile(hi / s, h + 1), np.ones(ni), np.full(h, sc.delta_th)])
    n_sep = n * (n - 1) // 2
    per_lo = np.concatenate(
        [
            np.zeros(n),
            np.ones(n_sep),
            np.full(n * m, -np.inf),
            np.zeros(m),
            [sc.delta_th],
        ]
    )
    per_hi = np.concatenate(
        [np.ones(n), np.full(n_sep, np.inf), np.zeros(n * m), np.ones(m), [np.inf]]
    )
    lbg = np.concatenate([np.tile(per_lo, h), np.full(n, -np.inf)])
    ubg = np.concatenate([np.tile(per_hi, h), np.zeros(n)])
    return _NLP(solver, nq, ni, h, lbx, ubx, lbg, ubg, report)


@dataclass
class WindowPlan:
    positions: np.ndarray  # (H+1, N, 3)
    serve: np.ndarray  # (H, N, M)
    slack: np.ndarray  # (H,)
    objective: float  # relaxed Σ_t C(t) (slack excluded), over the weighted slots
    slot_costs: np.ndarray  # (H,) relaxed C(t) of each slot
    uav_energy: np.ndarray  # (H, N) [J] planned flight + computing energy
    status: str  # IPOPT's return status
    iterations: int
    time: float

    @property
    def outcome(self) -> Status:
        """:func:`ipopt_outcome` of :attr:`status`: ``feasible``, ``limit`` or ``failed``."""
        return ipopt_outcome(self.status)


def solve_window(
    sc: Scenario,
    config: PlannerConfig,
    q0: np.ndarray,
    battery: np.ndarray,
    mt_pos: np.ndarray,
    task_bits: np.ndarray,
    weights: np.ndarray,
    guess_q: np.ndarray,
    guess_i: np.ndarray,
) -> WindowPlan:
    """Solve the window NLP from ``q0 (N, 3)``; guesses ``(H+1, N, 3)``, ``(H, N, M)``.

    Raises:
        KeyboardInterrupt: (or what the SIGINT handler raised) on a Ctrl-C during
            the IPOPT solve, once IPOPT has returned (within one iteration).
    """
    h = mt_pos.shape[0]
    nlp = window_nlp(sc, h, config)
    n, m = sc.n_uav, sc.n_mt
    lbx, ubx = nlp.lbx.copy(), nlp.ubx.copy()
    scale = config.position_scale
    lbx[: 3 * n] = ubx[: 3 * n] = q0.ravel(order="F") / scale
    guess_q = np.array(guess_q, float) / scale
    guess_q[0] = q0 / scale
    x0 = np.concatenate(
        [
            np.concatenate([g.ravel(order="F") for g in guess_q]),
            np.concatenate([g.ravel(order="F") for g in guess_i]),
            np.zeros(h),
        ]
    )
    x0 = np.clip(x0, lbx, ubx)
    p = np.concatenate(
        [
            np.stack([x.ravel(order="F") for x in mt_pos], axis=1).ravel(order="F"),
            np.asarray(task_bits, float).T.ravel(order="F"),
            weights,
            battery,
        ]
    )
    start = time.perf_counter()
    with reraised_interrupts() as raised:
        sol = nlp.solver(x0=x0, lbx=lbx, ubx=ubx, lbg=nlp.lbg, ubg=nlp.ubg, p=p)
    if raised:  # IPOPT stopped on a Ctrl-C: no plan
        raise raised[0]
    elapsed = time.perf_counter() - start
    stats = nlp.solver.stats()
    x = np.array(sol["x"]).ravel()
    qs = x[: nlp.n_q].reshape(h + 1, 3 * n) * scale
    positions = np.stack([row.reshape(n, 3, order="F") for row in qs])
    ii = x[nlp.n_q : nlp.n_q + nlp.n_i].reshape(h, n * m)
    serve = np.stack([row.reshape(n, m, order="F") for row in ii])
    slack = x[nlp.n_q + nlp.n_i :]
    reports = [
        nlp.slot_fn(
            positions[t].ravel(order="F"),
            positions[t + 1].ravel(order="F"),
            serve[t].ravel(order="F"),
            mt_pos[t].ravel(order="F"),
            task_bits[t],
        )
        for t in range(h)
    ]
    costs = np.array([float(rep[0]) for rep in reports])
    energy = np.array([np.asarray(rep[2]).ravel() for rep in reports])
    return WindowPlan(
        positions=positions,
        serve=serve,
        slack=slack,
        objective=float(np.dot(weights, costs)),
        slot_costs=costs,
        uav_energy=energy,
        status=str(stats["return_status"]),
        iterations=int(stats["iter_count"]),
        time=elapsed,
    )
