"""The offloading/migration problem of one slot: its perspective relaxation (a
certified lower bound, Clarabel) and rounding followed by the exact allocation.

With positions fixed (SPEC §10) and the flight of the slot given, the slot problem is
a mixed-integer convex program over the option of every MT — local, or served by a
covering UAV n and executed at k (k = n, or a neighbour of n for a migration) — and
the shares. Writing y_{m,o} ∈ {0, 1} for the options,

    C = const + Σ_m Σ_o lin_{m,o} y_{m,o}
        + Σ_{m,n} a_{m,n} I_{m,n}² / x_{m,n}            (uplink, I_{m,n} = Σ_k y_{m,n,k})
        + Σ_{m,n} (Σ_{k≠n} √b_{m,n,k} y_{m,n,k})² / z_{m,n}  (A2A from n)
        + Σ_{m,k} (c_m E_{m,k}² / φ_{m,k} + e_m φ_{m,k}² / E_{m,k})  (CPU at k)

with Σ_o y_{m,o} = 1, pool budgets Σ_m x_{m,n} ≤ 1 (fractions of each pool),
δ(t) = Σ δ_{n,m} I_{m,n} / M ≥ δ_th. On integer y every term equals the model's cost
(a I²/x = a/x when I = 1, 0 when I = 0): relaxing y to [0, 1] gives a convex program
whose optimum is a valid lower bound — the perspective relaxation. Each UAV's
battery (its computing energy within what the flight leaves) is a constraint of the
relaxation and of the allocation (:func:`solvers.allocate` lowers the CPU shares
where it binds), so no pattern is lost to a binding battery. The bound
reported is certified: weak duality evaluated at Clarabel's dual point made exactly
dual feasible, with rounding errors bounded (:func:`solvers.relaxation.
certified_bound`), so solver tolerances cannot put it above the optimum.

``method="relaxed"`` returns that bound; ``method="greedy"`` rounds the relaxation
(each MT takes its largest y, repaired towards δ_th if needed) and completes it with
:func:`solvers.allocate`; ``method="exact"`` is best-first branch and bound on the
options with these bounds and incumbents.
"""

import dataclasses
import heapq
import math
import time
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

import uavopt
from uavopt import Decision, Scenario, State
from uavopt import cost as C
from uavopt.channel import channel_state

from .allocation import CLARABEL_LEVELS, _compute_budget, allocate
from .relaxation import Relaxed, conic_relaxation

__all__ = [
    "SlotSolution",
    "all_options",
    "enumerate_slot",
    "max_similarity",
    "pattern_count",
    "slot_options",
    "solve_slot",
]

METHODS = ("exact", "relaxed", "greedy")
#: What :func:`solve_slot` returns where δ_th is out of reach (see there).
UNREACHABLE = ("cheapest", "most_similar")
#: Clarabel tolerances of the relaxations, tried in turn: a bound accurate to 1e-9
#: (absolute, C(t) is O(0.1)) is ample for the solver's default gap of 1e-6, and
#: saves interior-point iterations over the allocation's 1e-10.
RELAXATION_LEVELS = tuple(
    {**level, "tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol}
    for level, tol in zip(CLARABEL_LEVELS, (1e-9, 1e-8, 1e-7), strict=True)
)
#: A relaxed option above 1 - this counts as chosen (integral).
INTEGRAL_TOL = 1e-6
#: ``solve_slot(method="exact")`` enumerates every pattern (each completed by the
#: exact allocation, each with its weak-duality bound) when a slot has at most this
#: many: about 0.2 s here, less than a search on symmetric instances (clustered UAVs)
ENUM_PATTERNS = 20_000
#: ... and falls back to enumeration after a search that did not close the gap when
#: the slot has at most this many patterns (and the time limit leaves room)
ENUM_FALLBACK = 200_000
#: [s] the enumeration's cost per pattern used to check the time limit (measured here)
ENUM_SECONDS = 2e-5
#: relaxations a search may spend before that fallback enumeration
FALLBACK_NODES = 300
#: The statuses of :class:`SlotSolution` (see there).
STATUSES = ("optimal", "feasible", "limit", "infeasible", "bound")


@dataclass(frozen=True)
class SlotSolution:
    """The result of :func:`solve_slot` for one slot.

    Attributes:
        decision: the slot's :class:`uavopt.Decision` (``None`` for ``"relaxed"``).
        cost: C(t) of ``decision`` by :func:`uavopt.evaluate_slot` (nan if none).
        bound: certified lower bound on C(t) over every feasible decision.
        gap: (cost - bound) / |cost| (nan if no decision).
        nodes: relaxations solved.
        time: wall time [s] of the solve, everything included (the relaxations
            are built per node; cvxpy's form, built once per (N, M), is used only
            as a fallback).
        status: one of :data:`STATUSES`: ``"optimal"`` (the certified gap reached
            the request), ``"feasible"`` (a decision meeting δ_th and the battery,
            the gap not certified to the request: a time or node limit, or looser
            certificates), ``"limit"`` (no such decision found and none proven
            impossible: a limit, or the greedy rounding failed; the decision is
            the rounded relaxation's), ``"infeasible"`` (proven: no decision
            reaches δ_th within the batteries; ``shortfall`` says by how much δ_th
            is out of reach; the decision is the one :func:`solve_slot`'s
            ``unreachable`` asks for, by default the cheapest) or ``"bound"``
            (``method="relaxed"``).
        shortfall: δ_th minus the largest reachable δ(t) (0 when reachable).
    """

    decision: Decision | None
    cost: float
    bound: float
    gap: float
    nodes: int
    time: float
    status: str
    shortfall: float


def slot_options(sc: Scenario, state: State, channel: Any = None) -> dict[str, np.ndarray]:
    """Allowed options and cost coefficients of one slot, from the model's terms.

    ``channel``: the :class:`uavopt.channel.Channel` to use instead of the one at the
    state's positions (its ``cover``, ``links``, ``sinr`` and ``sinr_a2a`` are read;
    :mod:`solvers.horizon_bound` passes optimistic ones).

    Returns arrays for M MTs and N UAVs: ``allowed (M, N, N)`` (served by n, executed
    at k), ``a (M, N)``, ``b (M, N, N)``, ``c (M,)``, ``e (M,)`` (shares as fractions
    of each pool), ``lin_loc (M,)``, ``lin_off (M, N)``, ``delta (M, N)``, and the
    scalar ``w_energy`` = ω_E / E_batt [1/J] (``e`` / w_energy is a task's computing
    energy at a whole CPU [J]).
    """
    if state.batch_shape != ():
        raise ValueError(f"solve_slot takes one slot (batch shape ()), got {state.batch_shape}")
    ch = channel_state(sc, state.uav_pos, state.mt_pos) if channel is None else channel
    n, m = sc.n_uav, sc.n_mt
    u = np.asarray(state.task_bits, float)
    w_lat = sc.w_latency / (sc.horizon * sc.dt)
    w_en = sc.w_energy / sc.e_batt
    cover = ch.cover.T  # (M, N)
    links = ch.links | np.eye(n, dtype=bool)  # k = n: no migration
    allowed = cover[:, :, None] & links[None, :, :]
    one = np.ones((m, n))
    a = w_lat * C.uplink_latency(sc, u[:, None] * one, 1.0, ch.sinr.T) / sc.bw_uav
    sinr_a2a = np.where(np.eye(n, dtype=bool), 1.0, ch.sinr_a2a)  # diagonal unused
    b = w_lat * C.migration_latency(sc, u[:, None, None], 1.0, sinr_a2a[None]) / sc.bw_a2a
    b = np.where(np.eye(n, dtype=bool)[None], 0.0, b)
    c = w_lat * C.compute_latency(sc, u, 1.0) / sc.f_uav
    e = w_en * C.compute_energy(sc, u, 1.0) * sc.f_uav**2
    delta = uavopt.abg_similarity(sc, ch.sinr.T)
    lin_loc = w_lat * C.local_latency(sc, u) + w_en * C.local_energy(sc, u)
    lin_enc = w_lat * C.encode_latency(sc, u) + w_en * C.encode_energy(sc, u)
    lin_off = lin_enc[:, None] - sc.w_similarity * delta / m
    return dict(allowed=allowed, a=a, b=b, c=c, e=e, lin_loc=lin_loc, lin_off=lin_off,
                delta=delta, w_energy=w_en)  # fmt: skip


@lru_cache(maxsize=8)
def _relaxation(n: int, m: int) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """The perspective relaxation as a DPP problem, built once per (N, M)."""
    import cvxpy as cp

    y = cp.Variable((m, n * n), nonneg=True, name="y")  # option (n, k) at column n*N + k
    y_loc = cp.Variable(m, nonneg=True, name="y_loc")
    x = cp.Variable((m, n), nonneg=True, name="x")
    z = cp.Variable((m, n), nonneg=True, name="z")
    phi = cp.Variable((m, n), nonneg=True, name="phi")
    p = {
        "allowed": cp.Parameter((m, n * n), nonneg=True),
        "allow_loc": cp.Parameter(m, nonneg=True),
        "sqrt_a": cp.Parameter((m, n), nonneg=True),
        "sqrt_b": cp.Parameter((m, n * n), nonneg=True),
        "sqrt_c": cp.Parameter(m, nonneg=True),
        "sqrt_e": cp.Parameter(m, nonneg=True),
        "lin_loc": cp.Parameter(m),
        "lin_off": cp.Parameter((m, n)),
        "delta": cp.Parameter((m, n), nonneg=True),
        "delta_th": cp.Parameter(nonneg=True),
    }
    serve = np.zeros((n * n, n))  # y @ serve -> I (M, N): served by n
    execute = np.zeros((n * n, n))  # y @ execute -> E (M, N): executed at k
    for s in range(n):
        for k in range(n):
            serve[s * n + k, s] = 1.0
            execute[s * n + k, k] = 1.0
    big_i = y @ serve
    big_e = y @ execute
    terms = [p["lin_loc"] @ y_loc, cp.sum(cp.multiply(p["lin_off"], big_i))]
    for i in range(m):
        for s in range(n):
            terms.append(cp.quad_over_lin(p["sqrt_a"][i, s] * big_i[i, s], x[i, s]))
            mig = [p["sqrt_b"][i, s * n + k] * y[i, s * n + k] for k in range(n) if k != s]
            if mig:
                terms.append(cp.quad_over_lin(cp.sum(cp.hstack(mig)), z[i, s]))
        for k in range(n):
            terms.append(cp.quad_over_lin(p["sqrt_c"][i] * big_e[i, k], phi[i, k]))
            terms.append(cp.quad_over_lin(p["sqrt_e"][i] * phi[i, k], big_e[i, k]))
    cons = [
        y <= p["allowed"],
        y_loc <= p["allow_loc"],
        cp.sum(y, axis=1) + y_loc == 1,
        cp.sum(x, axis=0) <= 1,
        cp.sum(z, axis=0) <= 1,
        cp.sum(phi, axis=0) <= 1,
        x <= big_i,
        phi <= big_e,
        cp.sum(cp.multiply(p["delta"], big_i)) >= m * p["delta_th"],
    ]
    prob = cp.Problem(cp.Minimize(cp.sum(cp.hstack(terms))), cons)
    assert prob.is_dpp()
    # cvxpy compiles a DPP problem at its first solve: do it here, once, on a
    # trivial instance, so that no timed solve pays for it.
    for par in p.values():
        par.value = np.ones(par.shape) if par.shape else 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver="CLARABEL")
    return prob, {"y": y, "y_loc": y_loc}, p


def _solve_relaxation(
    sc: Scenario,
    opts: dict[str, np.ndarray],
    allowed: np.ndarray | None = None,
    budget: np.ndarray | None = None,
    fallback: bool = True,
    time_limit: float | None = None,
) -> Relaxed:
    """The relaxation with the options ``allowed (M, 1 + N²)`` (column 0 local, then
    (s, k) at 1 + s N + k); returns :class:`solvers.relaxation.Relaxed` (status,
    value, y (M, 1 + N²), reduced costs or None).

    Solved by :func:`solvers.relaxation.conic_relaxation` (Clarabel on the conic
    program built directly, forbidden options left out), whose value is a certified
    lower bound; only when no tolerance level ends with a certificate there does the
    cvxpy statement of the same program (:func:`_relaxation`) get solved instead, for
    its y, with the bound -inf (uncertified) and no reduced costs, unless
    ``fallback`` is False; status
    ``"failed"`` (bound -inf, y None) when neither gives a solution. ``budget (N,)``
    [J]: the batteries left for computing (:func:`solvers.relaxation.
    conic_relaxation`); ``time_limit`` [s]: Clarabel's, over all its levels.
    """
    if allowed is None:
        allowed = all_options(opts)
    res = conic_relaxation(
        opts, allowed, sc.delta_th, RELAXATION_LEVELS, budget=budget, time_limit=time_limit
    )
    if res.status is not None:
        return res
    if not fallback:  # under a time limit: cvxpy's first build can take seconds
        return Relaxed("failed", -np.inf, None, None)
    try:
        status, _value, y = _solve_relaxation_cvxpy(sc, opts, allowed)
    except RuntimeError:
        return Relaxed("failed", -np.inf, None, None)
    if status == "infeasible":  # the exact test said reachable: numerical, not proof
        return Relaxed("failed", -np.inf, None, None)
    # cvxpy's optimum is not certified (the direct form's is): no bound from it
    return Relaxed(status, -np.inf, y, None)


def _solve_relaxation_cvxpy(
    sc: Scenario, opts: dict[str, np.ndarray], allowed: np.ndarray
) -> tuple[str, float, Any]:
    """The relaxation through cvxpy's DPP problem (the reference form): (status,
    solver's optimum, y); the optimum is as accurate as Clarabel's tolerances, not
    certified."""
    import cvxpy as cp

    n, m = sc.n_uav, sc.n_mt
    prob, v, p = _relaxation(n, m)
    p["allowed"].value = allowed[:, 1:].astype(float)
    p["allow_loc"].value = allowed[:, 0].astype(float)
    p["sqrt_a"].value = np.sqrt(opts["a"])
    p["sqrt_b"].value = np.sqrt(opts["b"]).reshape(m, n * n)
    p["sqrt_c"].value = np.sqrt(opts["c"])
    p["sqrt_e"].value = np.sqrt(opts["e"])
    p["lin_loc"].value = opts["lin_loc"]
    p["lin_off"].value = opts["lin_off"]
    p["delta"].value = opts["delta"]
    p["delta_th"].value = sc.delta_th
    for level in RELAXATION_LEVELS:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                prob.solve(solver="CLARABEL", max_iter=400, **level)
        except cp.error.SolverError:
            continue
        if prob.status in ("optimal", "infeasible"):
            break
    if prob.status not in ("optimal", "optimal_inaccurate", "infeasible"):
        raise RuntimeError(f"the relaxation ended with status {prob.status!r}")
    if prob.status == "infeasible":
        return "infeasible", np.inf, None
    y = np.concatenate([v["y_loc"].value[:, None], v["y"].value], axis=1)
    return prob.status, float(prob.value), np.where(allowed, y, 0.0)


def all_options(opts: dict[str, np.ndarray]) -> np.ndarray:
    """``(M, 1 + N²)`` bool: local, then every (serving s, executing k) allowed."""
    m = opts["allowed"].shape[0]
    return np.concatenate([np.ones((m, 1), bool), opts["allowed"].reshape(m, -1)], axis=1)


def flight_energy_term(sc: Scenario, flight: tuple[np.ndarray, ...]) -> float:
    """ω_E Σ_n E_fly_n / E_batt: the part of C(t) the flight decision fixes."""
    return float(sc.w_energy * np.sum(sc.dt * C.propulsion_power(sc, flight[0])) / sc.e_batt)


def _best_similarity(opts: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per MT, the covering UAV of largest δ and that δ (0 where nobody covers)."""
    delta = np.where(opts["allowed"].any(axis=2), opts["delta"], -np.inf)  # (M, N)
    top = delta.max(axis=1)
    return delta.argmax(axis=1), np.where(np.isfinite(top), top, 0.0)


def _meets(sc: Scenario, metrics: uavopt.SlotMetrics) -> np.ndarray:
    """``(...)`` bool: δ(t) ≥ δ_th and no battery runs out."""
    return (metrics.similarity >= sc.delta_th) & (metrics.violations["battery"] == 0)


def _round(sc: Scenario, opts: dict[str, np.ndarray], y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each MT takes its largest relaxed option; while δ(t) < δ_th, the MT that gains
    most similarity by moving to its best-δ UAV (without migration) moves."""
    n, m = sc.n_uav, sc.n_mt
    pick = np.argmax(np.where(all_options(opts), y, -np.inf), axis=1)  # 0 local, else 1+sN+k
    serv = np.where(pick > 0, (pick - 1) // n, -1)
    exe = np.where(pick > 0, (pick - 1) % n, -1)
    best, best_delta = _best_similarity(opts)
    for _ in range(m):
        got = np.where(serv >= 0, opts["delta"][np.arange(m), np.maximum(serv, 0)], 0.0)
        if got.mean() >= sc.delta_th:
            break
        gain = best_delta - got
        if gain.max() <= 0:
            break
        i = int(np.argmax(gain))
        serv[i], exe[i] = best[i], best[i]
    migrate = np.where((serv >= 0) & (exe != serv), exe, -1)
    return serv.astype(np.int64), migrate.astype(np.int64)


def _complete(sc, state, offload, migrate, flight) -> tuple[float, Decision, bool]:
    """Exact shares of a pattern; (C(t), decision, meets δ_th and the battery)."""
    res = allocate(sc, state, offload, migrate, flight=flight)
    return float(res.cost), res.decision, bool(_meets(sc, res.metrics))


def _local_search(
    sc: Scenario,
    state: State,
    opts: dict[str, np.ndarray],
    offload: np.ndarray,
    migrate: np.ndarray,
    flight: tuple[np.ndarray, ...],
    rounds: int = 20,
    deadline: float | None = None,
    chunk: int | None = None,
) -> tuple[float, Decision | None]:
    """Best-improvement 1-opt search from a pattern: every single-MT change of option
    is completed by batched :func:`allocate` calls (``chunk`` patterns each) per
    round. Returns the best (C(t), decision) meeting δ_th and the battery, or (inf,
    None). Stops at ``deadline`` (``time.perf_counter()`` value) between chunks
    (default size: about 2e5 MT entries a chunk, so that one takes well under 0.1 s)."""
    m, n = sc.n_mt, sc.n_uav
    chunk = max(16, min(2048, 200_000 // m)) if chunk is None else chunk
    moves = [(-1, -1)] + [(s, k) for s in range(n) for k in range(n)]
    best_cost, best_dec = np.inf, None
    cur = (offload.copy(), migrate.copy())
    for _ in range(rounds):
        cand_off, cand_mig = [cur[0]], [cur[1]]
        for i in range(m):
            for s, k in moves:
                if s >= 0 and not opts["allowed"][i, s, k]:
                    continue
                mig = -1 if (s < 0 or k == s) else k
                if cur[0][i] == s and cur[1][i] == mig:
                    continue
                o, g = cur[0].copy(), cur[1].copy()
                o[i], g[i] = s, mig
                cand_off.append(o)
                cand_mig.append(g)
        offs, migs = np.array(cand_off), np.array(cand_mig)
        round_cost, round_dec, round_pat = np.inf, None, None
        for lo in range(0, len(offs), chunk):
            if deadline is not None and time.perf_counter() > deadline:
                break
            o, g = offs[lo : lo + chunk], migs[lo : lo + chunk]
            batch = (len(o),)
            fl = tuple(np.broadcast_to(f, (*batch, n)).copy() for f in flight)
            res = allocate(sc, state.tile(batch), o, g, flight=fl)
            ok = _meets(sc, res.metrics)
            if not ok.any():
                continue
            j = int(np.argmin(np.where(ok, res.cost, np.inf)))
            if res.cost[j] < round_cost:
                round_cost, round_dec = float(res.cost[j]), res.decision.index(j)
                round_pat = (o[j], g[j])
        if round_dec is None or round_cost >= best_cost:
            break
        best_cost, best_dec, cur = round_cost, round_dec, round_pat
        if deadline is not None and time.perf_counter() > deadline:
            break
    return best_cost, best_dec


def _reach(opts: dict[str, np.ndarray]) -> float:
    """The largest δ(t) of the slot's options: every MT on its best covering link
    (local gives δ = 0)."""
    return float(np.maximum(_best_similarity(opts)[1], 0.0).mean())


def max_similarity(sc: Scenario, state: State) -> float:
    """The largest δ(t) any decision reaches at the state's positions: every MT on
    its best covering link (local: δ = 0). δ_th is reachable iff it is at least δ_th."""
    return _reach(slot_options(sc, state))


def _max_similarity_y(sc: Scenario, opts: dict[str, np.ndarray]) -> np.ndarray:
    """Relaxed-option weights that send every MT to its best-similarity UAV."""
    m, n = sc.n_mt, sc.n_uav
    y = np.zeros((m, 1 + n * n))
    best, _delta = _best_similarity(opts)
    y[np.arange(m), 1 + best * n + best] = 1.0
    y[~opts["allowed"].any(axis=(1, 2)), 0] = 2.0  # covered by nobody: local
    return y


def solve_slot(
    sc: Scenario,
    state: State,
    method: str = "exact",
    gap: float = 1e-6,
    time_limit: float | None = None,
    flight: tuple[Any, Any, Any] | None = None,
    node_limit: int | None = None,
    enumerate_below: int = ENUM_PATTERNS,
    unreachable: str = "cheapest",
) -> SlotSolution:
    """Solve the offloading/migration/allocation problem of one slot.

    Args:
        sc: the scenario.
        state: one slot's state (batch shape ``()``, numpy).
        method: ``"exact"`` (branch and bound on the options, perspective-relaxation
            bounds), ``"relaxed"`` (the root bound alone) or ``"greedy"`` (rounding of
            the root relaxation + :func:`solvers.allocate`, no search).
        gap: relative optimality gap at which ``"exact"`` stops.
        time_limit: wall-time limit [s] of ``"exact"``; the best decision so far is
            returned with status ``"feasible"`` (``"limit"`` if none met δ_th yet)
            when it is reached. The clock covers everything: under a time limit
            the cvxpy fallback (seconds to build at M = 14) is not used.
        flight: (speed, heading, pitch) ``(N,)`` of the slot; default hover. The
            reported cost is C(t) at this flight.
        node_limit: at most this many relaxations in ``"exact"`` (the root counts);
            unlike ``time_limit`` the result then does not depend on the machine's
            load. When reached, the status is ``"feasible"`` unless the gap closed.
        enumerate_below: ``"exact"`` enumerates every pattern instead of searching
            when the slot has at most this many (:data:`ENUM_PATTERNS`; 0: never),
            and after a search that left the gap open when it has at most
            :data:`ENUM_FALLBACK` and no ``node_limit`` is set (``nodes`` then
            counts the relaxations only). The enumeration's bound is the least
            weak-duality bound of the patterns that reach δ_th.
        unreachable: the decision returned where no decision meets δ_th within the
            batteries (status ``"infeasible"``): ``"cheapest"`` (default) the least
            C(t) with δ_th dropped (the same search, same limits), because the
            semantic penalty is a step (SPEC §9: pen_semantic once δ(t) < δ_th,
            whatever the shortfall), so every decision below δ_th pays the same
            penalty and the least C(t) is the best reward; ``"most_similar"`` the
            decision of largest similarity (every MT to its best-δ UAV), completed
            with the exact shares.

    Returns:
        :class:`SlotSolution` (its ``status`` says what is proven: ``"optimal"``,
        ``"feasible"``, ``"limit"``, ``"infeasible"``, ``"bound"``). Where δ_th cannot
        be reached, ``shortfall`` says by how much and the ``unreachable`` decision
        is returned, never an exception.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    if unreachable not in UNREACHABLE:
        raise ValueError(f"unreachable must be one of {UNREACHABLE}, got {unreachable!r}")
    if not gap >= 0:
        raise ValueError(f"gap must be >= 0, got {gap}")
    if node_limit is not None and node_limit < 1:
        raise ValueError(f"node_limit must be >= 1 or None, got {node_limit}")
    start = time.perf_counter()
    flight = uavopt.policies.hover(sc, state) if flight is None else flight
    flight = tuple(np.asarray(f, float) for f in flight)
    opts = slot_options(sc, state)
    shortfall = max(0.0, sc.delta_th - _reach(opts))
    const = flight_energy_term(sc, flight)
    budget = _compute_budget(sc, state, flight)  # the battery binds in every relaxation
    root = all_options(opts)
    fallback = time_limit is None  # the clock covers set-up: no cvxpy build under it
    left = None if time_limit is None else max(1e-3, time_limit - (time.perf_counter() - start))
    rel = _solve_relaxation(sc, opts, root, budget, fallback, left)
    status, value, y = rel.status, rel.value, rel.y
    bound = value + const if status != "infeasible" else np.inf
    if status == "failed":  # no relaxation solved: no bound, round the best-δ options
        y = _max_similarity_y(sc, opts)

    def elapsed() -> float:
        return time.perf_counter() - start

    def unreachable_decision() -> tuple[float, Decision]:
        """The decision returned where δ_th is out of reach (``unreachable``)."""
        if unreachable == "cheapest" and sc.delta_th > 0:
            left = None if time_limit is None else max(1e-3, time_limit - elapsed())
            free = solve_slot(dataclasses.replace(sc, delta_th=0.0), state, method, gap, left,
                              flight, node_limit, enumerate_below, "most_similar")  # fmt: skip
            if free.status != "infeasible":  # else a battery breaks whatever is done
                return free.cost, free.decision
        cost, dec, _ok = _complete(sc, state, *_round(sc, opts, _max_similarity_y(sc, opts)),
                                   flight)  # fmt: skip
        return cost, dec

    if method == "relaxed":
        st = "bound" if status != "infeasible" else "infeasible"
        return SlotSolution(None, np.nan, bound, np.nan, 1, elapsed(), st, shortfall)
    if status == "infeasible":  # δ_th out of reach: the ``unreachable`` decision
        cost, dec = unreachable_decision()
        return SlotSolution(dec, cost, np.inf, np.nan, 1, elapsed(), "infeasible", shortfall)
    count = pattern_count(opts)

    def enumerated(prior: SlotSolution | None) -> SlotSolution:
        best, dec, _count, lb = _enumerate(sc, state, flight, opts=opts)
        nodes = 1 if prior is None else prior.nodes
        if prior is not None:
            lb = max(lb, prior.bound)  # both certified: the larger holds
            if prior.decision is not None and prior.status != "limit" and prior.cost < best:
                best, dec = prior.cost, prior.decision
        if dec is None:  # every pattern tried: none meets δ_th within the batteries
            c, d = unreachable_decision()
            return SlotSolution(d, c, np.inf, np.nan, nodes, elapsed(), "infeasible", shortfall)
        g = max(0.0, (best - lb) / abs(best))
        st = "optimal" if g <= gap else "feasible"
        return SlotSolution(dec, best, min(lb, best), g, nodes, elapsed(), st, shortfall)

    if method == "exact" and count <= enumerate_below:
        return enumerated(None)
    # an open search may end in an enumeration (no node limit, few enough patterns)
    fallback_ok = node_limit is None and enumerate_below > 0 and count <= ENUM_FALLBACK

    def maybe_enumerate(sol: SlotSolution) -> SlotSolution:
        """A search that left the gap open: enumerate where that is cheap enough."""
        if sol.status == "optimal" or not fallback_ok:
            return sol
        if time_limit is not None and elapsed() + ENUM_SECONDS * count > time_limit:
            return sol
        return enumerated(sol)

    best_cost, best_dec = np.inf, None
    seen: set[bytes] = set()  # rounded patterns already completed

    def consider(y_node: np.ndarray) -> None:
        nonlocal best_cost, best_dec
        pattern = _round(sc, opts, y_node)
        key = np.concatenate(pattern).tobytes()
        if key in seen:  # deeper nodes often round to a pattern met before
            return
        seen.add(key)
        cost, dec, ok = _complete(sc, state, *pattern, flight)
        if ok and cost < best_cost:
            best_cost, best_dec = cost, dec

    consider(y)
    nodes = 1
    if best_dec is not None and method == "exact":  # polish the first incumbent
        deadline = None if time_limit is None else start + time_limit
        ls_cost, ls_dec = _local_search(sc, state, opts, best_dec.offload, best_dec.migrate,
                                        flight, deadline=deadline)  # fmt: skip
        if ls_cost < best_cost:
            best_cost, best_dec = ls_cost, ls_dec
    if method == "greedy":
        if best_dec is None:
            cost, dec, _ok = _complete(sc, state, *_round(sc, opts, y), flight)
            return SlotSolution(dec, cost, bound, np.nan, 1, elapsed(), "limit", shortfall)
        g = max(0.0, (best_cost - bound) / abs(best_cost))
        return SlotSolution(best_dec, best_cost, bound, g, 1, elapsed(), "feasible", shortfall)

    def closed(lb: float) -> bool:
        return lb >= best_cost - gap * abs(best_cost)

    def fixed(allowed: np.ndarray, base: float, reduced: Any) -> tuple[np.ndarray | None, float]:
        """Reduced-cost fixing at the incumbent: the options of ``allowed`` whose
        certified reduced costs (at a relaxation of value ``base``, this node's or an
        ancestor's) prove that taking them, or leaving them, cannot beat the
        incumbent are dropped, or made the MT's only option.
        Returns (the options left, None when none is left for some MT; the least
        bound of what was cut off)."""
        if reduced is None or not np.isfinite(best_cost):
            return allowed, np.inf
        # the incumbent itself, not less the gap: what is cut off stays at least the
        # final incumbent's cost however much that improves later, so the gap
        # reported never widens through the cut
        threshold = best_cost
        margin = 8 * np.finfo(float).eps * (abs(base) + np.abs(reduced))  # the sums' rounding
        with np.errstate(invalid="ignore"):
            cost_in = base + np.maximum(reduced, 0.0) - margin  # every decision taking it
            cost_out = base + np.maximum(-reduced, 0.0) - margin  # every one leaving it
            drop = allowed & (cost_in >= threshold)
            must = allowed & (cost_out >= threshold)
        if not drop.any() and not must.any():
            return allowed, np.inf
        cut = min(np.min(cost_in[drop], initial=np.inf), np.min(cost_out[must], initial=np.inf))
        left = allowed & ~drop
        rows = must.any(axis=1)
        left[rows] &= must[rows]
        if not left.any(axis=1).all() or (must.sum(axis=1) > 1).any():
            return None, cut
        return left, cut

    # where an enumeration can follow, the search stops in time to leave it room
    search_nodes = FALLBACK_NODES if fallback_ok else node_limit
    search_time = time_limit
    if fallback_ok and time_limit is not None:
        search_time = max(0.0, time_limit - ENUM_SECONDS * count)

    # Best-first search. A node enters the heap with its parent's bound and is solved
    # only when it is popped, so nodes that the incumbent closes are never solved.
    # A heap entry: (bound, tie-break, options, relaxed y or None, (value, reduced
    # costs) of the latest relaxation solved on it or an ancestor, for fixing).
    heap: list[tuple[float, int, np.ndarray, Any, Any]] = [
        (bound, 0, root, y, (bound, rel.reduced))
    ]
    floor = np.inf  # the smallest bound of every node closed by the gap test
    made = 0
    while heap:
        lb, _, allowed, y_node, dual = heapq.heappop(heap)
        if closed(lb):  # every open node is at least lb: done
            floor = min(floor, lb)
            heap.clear()
            break
        out_of_time = search_time is not None and elapsed() > search_time
        if out_of_time or (search_nodes is not None and nodes >= search_nodes):
            heapq.heappush(heap, (lb, -1, allowed, y_node, dual))
            break
        if y_node is None:  # solve the node now, on what the incumbent leaves of it
            allowed, cut = fixed(allowed, *dual)
            floor = min(floor, cut)
            if allowed is None:
                continue
            left = None if search_time is None else max(1e-3, search_time - elapsed())
            rel_c = _solve_relaxation(sc, opts, allowed, budget, fallback, left)
            y_node = rel_c.y
            nodes += 1
            if rel_c.status == "infeasible":
                continue
            if rel_c.status == "failed":  # unexplored: its parent's bound stays in the result
                floor = min(floor, lb)
                continue
            lb = max(lb, rel_c.value + const)
            dual = (rel_c.value + const, rel_c.reduced)
            consider(np.where(allowed, y_node, 0.0))
            if closed(lb):
                floor = min(floor, lb)
                continue
        narrowed, cut = fixed(allowed, *dual)
        floor = min(floor, cut)
        if narrowed is None:
            continue
        if narrowed is not allowed:  # fewer options: its own relaxation bounds it better
            made += 1
            heapq.heappush(heap, (lb, made, narrowed, None, dual))
            continue
        weight = np.where(allowed, y_node, -np.inf)
        top = weight.max(axis=1)
        fractional = top < 1.0 - INTEGRAL_TOL
        if not fractional.any():
            # integral: its pattern was completed when the node was solved; its bound
            # stays in the reported one (the completion may be dearer: the battery)
            floor = min(floor, lb)
            continue
        i = int(np.argmin(np.where(fractional, top, np.inf)))
        o = int(np.argmax(weight[i]))
        fix = allowed.copy()
        fix[i] = False
        fix[i, o] = True
        drop = allowed.copy()
        drop[i, o] = False
        for child in (fix, drop):
            made += 1
            heapq.heappush(heap, (lb, made, child, None, dual))
    lower = min([best_cost, floor] + [h[0] for h in heap])
    if best_dec is None:  # reachable in the relaxation, yet no pattern met δ_th
        # proven only if every node ended infeasible (no limit, no unexplored node)
        st = "infeasible" if not heap and floor == np.inf else "limit"
        if st == "infeasible":
            cost, dec = unreachable_decision()
        else:
            cost, dec, _ok = _complete(sc, state, *_round(sc, opts, y), flight)
        out = SlotSolution(dec, cost, lower, np.nan, nodes, elapsed(), st, shortfall)
        return out if st == "infeasible" else maybe_enumerate(out)
    g = max(0.0, (best_cost - lower) / abs(best_cost))
    # "optimal" only where the certified gap reached the request (an exhausted tree
    # whose certificates stay looser than ``gap`` is reported as feasible)
    st = "optimal" if g <= gap else "feasible"
    out = SlotSolution(best_dec, best_cost, lower, g, nodes, elapsed(), st, shortfall)
    return maybe_enumerate(out)


def _pattern_choices(opts: dict[str, np.ndarray]) -> list[list[tuple[int, int]]]:
    """Per MT, its (serving UAV, migration target) options, local (-1, -1) first."""
    per_mt = []
    for m in range(opts["allowed"].shape[0]):
        choices = [(-1, -1)]
        for s, k in zip(*np.nonzero(opts["allowed"][m]), strict=True):
            choices.append((int(s), -1 if k == s else int(k)))
        per_mt.append(choices)
    return per_mt


def pattern_count(opts: dict[str, np.ndarray]) -> int:
    """The number of offloading/migration patterns of a slot (local counts)."""
    m = opts["allowed"].shape[0]
    # exact (a Python int): a float product overflows to inf beyond M ~ 500
    return math.prod(1 + int(k) for k in opts["allowed"].reshape(m, -1).sum(1))


def _enumerate(
    sc: Scenario,
    state: State,
    flight: tuple[np.ndarray, ...],
    chunk: int = 100_000,
    opts: dict[str, np.ndarray] | None = None,
) -> tuple[float, Decision | None, int, float]:
    """Every pattern completed by :func:`allocate` at ``flight``: (best C(t) meeting
    δ_th and the battery, its decision, patterns, certified bound). The bound is the
    least :attr:`Allocation.lower` (weak duality per pattern) over the patterns that
    reach δ_th (an exact test: δ(t) depends on the pattern only); inf when none.
    ``opts``: the slot's :func:`slot_options`, when the caller has them."""
    import itertools

    opts = slot_options(sc, state) if opts is None else opts
    best, best_dec, count, bound = np.inf, None, 0, np.inf
    patterns = itertools.product(*_pattern_choices(opts))
    fl = tuple(np.broadcast_to(f, (chunk, sc.n_uav)) for f in flight)
    while block := list(itertools.islice(patterns, chunk)):
        combos = np.array(block)  # (P, M, 2)
        p = len(combos)
        count += p
        tiled = state.tile((p,))
        res = allocate(sc, tiled, combos[..., 0], combos[..., 1], flight=tuple(f[:p] for f in fl))
        reach = res.metrics.similarity >= sc.delta_th
        if reach.any():
            bound = min(bound, float(np.min(res.lower[reach])))
        ok = _meets(sc, res.metrics)
        if ok.any():
            j = int(np.argmin(np.where(ok, res.cost, np.inf)))
            if res.cost[j] < best:
                best, best_dec = float(res.cost[j]), res.decision.index(j)
    return best, best_dec, count, bound


def enumerate_slot(
    sc: Scenario, state: State, chunk: int = 100_000
) -> tuple[float, Decision | None, int]:
    """Exhaustive search: the best C(t) (hover flight) over every offloading/migration
    pattern meeting δ_th and the battery, each completed by :func:`allocate`, in
    batches of ``chunk`` patterns. Returns (cost, decision, number of patterns); cost
    is inf and decision None when no pattern meets δ_th. Exponential in M: a
    reference for small instances."""
    flight = tuple(np.asarray(f, float) for f in uavopt.policies.hover(sc, state))
    best, dec, count, _bound = _enumerate(sc, state, flight, chunk)
    return best, dec, count
