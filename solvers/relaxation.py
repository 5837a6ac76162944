"""The perspective relaxation of one slot as a conic program handed to Clarabel directly.

The relaxation is the one :func:`relaxation_cvxpy` states in cvxpy (the
reference the tests compare with, and the fallback): relaxed options y ∈ [0, 1] per MT
(local, or served by s and executed at k), the uplink, A2A and CPU shares x, z, φ, and
every share-dependent term of C(t) in perspective form,

    a I²/x,  (Σ_k √b y)²/z,  c E²/φ,  e φ²/E    with  I = Σ_k y_sk,  E = Σ_s y_sk,

written as rotated second-order cones u² ≤ t v, i.e. (t + v, 2u, t − v) ∈ SOC(3).

Options a branch-and-bound node forbids are not fixed at 0 by a bound, as a
parametrised cvxpy problem must do: they are left out of the program, with every
share and epigraph variable that only they use. A deep node is then a smaller cone
program, and building it from index arithmetic costs far less than cvxpy's
canonicalisation (the profile of ``solve_slot`` at M = 10 had that at a third of the
time of a node). Clarabel is called on the matrices as built.

The value returned is a **certified** lower bound, not Clarabel's objective: an
interior-point solution meets its tolerances only approximately, and its primal and
dual objectives were seen above the relaxation's true optimum (by up to 3e-6
relative). The bound is evaluated from Clarabel's dual point ``z`` by weak duality
after making ``z`` exactly dual feasible, in the manner of Neumaier and Shcherbina
(2004, "Safe bounds in linear and mixed-integer linear programming"), extended to the
second-order cones (:func:`certified_bound`). Infeasibility is decided exactly by a
linear test, never from a solver status (:func:`similarity_reachable`).

:func:`solve_relaxation` is what :func:`solvers.solve_slot` calls (the conic form,
with the cvxpy statement :func:`relaxation_cvxpy` as its uncertified fallback). The
module holds both forms and the certificate together (about 550 lines) because the
tests compare them with each other.
"""

import time
import warnings
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from uavopt import Scenario

from .allocation import CLARABEL_LEVELS
from .slot_problem import SlotOptions, all_options

__all__ = [
    "CONIC_LEVELS",
    "RELAXATION_LEVELS",
    "Relaxed",
    "certified_bound",
    "certified_costs",
    "conic_relaxation",
    "relaxation_cvxpy",
    "similarity_reachable",
    "solve_relaxation",
    "solve_relaxation_cvxpy",
]

_EPS = np.finfo(float).eps

#: Clarabel tolerances of the relaxations, tried in turn: a bound accurate to 1e-9
#: (absolute, C(t) is O(0.1)) is ample for the solver's default gap of 1e-6, and
#: saves interior-point iterations over the allocation's 1e-10.
RELAXATION_LEVELS = tuple(
    {**level, "tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol}
    for level, tol in zip(CLARABEL_LEVELS, (1e-9, 1e-8, 1e-7), strict=True)
)

#: The levels of the directly built cone program (:func:`solve_relaxation`): the
#: first two without Clarabel's equilibration, then :data:`RELAXATION_LEVELS`' last
#: two with it. These programs are small and well scaled (the battery rows are
#: scaled to O(1)); equilibration cost about 7 more interior-point iterations on
#: them (21 against 15 on the M = 10 roots of benchmarks/slot_solvers.py's with-link
#: states), and every bound is certified from the dual point whatever the solver's
#: accuracy. (cvxpy's statement, with forbidden options bounded at 0, needs it.)
CONIC_LEVELS = (
    *({**level, "equilibrate_enable": False} for level in RELAXATION_LEVELS[:2]),
    *RELAXATION_LEVELS[1:],
)

_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    # stopped by the time limit: its dual point still gives a valid certificate
    "MaxTime": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible",
}


class Relaxed(NamedTuple):
    """The result of :func:`conic_relaxation` (see there)."""

    status: str | None
    value: float
    y: np.ndarray | None
    reduced: np.ndarray | None


def _pairs(mt: np.ndarray, uav: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Unique (MT, UAV) pairs of the options and each option's pair index."""
    key = mt * n + uav
    uniq, inv = np.unique(key, return_inverse=True)
    return uniq, inv


def similarity_reachable(opts: SlotOptions, allowed: np.ndarray, delta_th: float) -> bool:
    """Whether the relaxation with the options ``allowed (M, 1 + N²)`` is feasible:
    Σ_m max over m's allowed options of δ (local: 0) ≥ M δ_th (the similarity
    constraint at its most favourable choice; every other constraint of the
    relaxation can always be met, with positive shares on every pool), and every MT
    keeps an option. Exact up to the rounding of one sum of M terms, which is
    resolved towards "reachable" (the bound then stays valid)."""
    m, _cols = allowed.shape
    n = opts.a.shape[1]
    if not allowed.any(axis=1).all():
        return False
    sim = np.zeros((m, allowed.shape[1]))
    sim[:, 1:] = np.repeat(opts.delta, n, axis=1)  # option (s, k) has δ_{m,s}
    best = np.where(allowed, sim, -np.inf).max(axis=1)
    total = float(np.sum(best))
    return total >= m * delta_th - 4 * m * _EPS * max(1.0, float(np.abs(best).sum()))


def certified_bound(
    q: np.ndarray,
    a_mat: "Any",
    b_vec: np.ndarray,
    n_zero: int,
    n_nonneg: int,
    z: np.ndarray,
    upper: np.ndarray,
) -> float:
    """A lower bound on ``min q'x s.t. A x + s = b, s ∈ K`` from any dual point ``z``
    (:func:`certified_costs` without the reduced costs)."""
    return certified_costs(q, a_mat, b_vec, n_zero, n_nonneg, z, upper)[0]


def certified_costs(
    q: np.ndarray,
    a_mat: "Any",
    b_vec: np.ndarray,
    n_zero: int,
    n_nonneg: int,
    z: np.ndarray,
    upper: np.ndarray,
) -> tuple[float, np.ndarray]:
    """A lower bound on ``min q'x s.t. A x + s = b, s ∈ K``, valid whatever the
    accuracy of the dual point ``z`` it is computed from.

    K is {0}^n_zero × R+^n_nonneg × SOC(3)^k (Clarabel's order). For any ẑ in the
    dual cone K* and any feasible x, ẑ's ≥ 0 gives q'x ≥ r'x - b'ẑ with the dual
    residual r = q + A'ẑ, so ``q'x ≥ -b'ẑ + Σ_i min(0, r_i) upper_i`` when
    0 ≤ x ≤ upper. The first n rows of the nonnegative cone must be x_i ≥ 0 in
    column order (as :func:`conic_relaxation` builds them); their duals are set to 0,
    the bound 0 ≤ x ≤ upper standing in for them. ẑ is z made exactly dual feasible:
    nonnegative parts clipped at 0; in each cone (z0, z1, z2) z0 raised to
    ‖(z1, z2)‖ if below; and, for every variable without a finite upper bound (an
    epigraph), every cone whose row holds it scaled down until that variable's
    residual is positive (a cone stays a cone under scaling; these rows have b = 0,
    so the objective -b'ẑ does not change).
    Rounding errors of r and b'ẑ are bounded (γ_k of Higham's standard model) and
    subtracted, so the value is ≤ the true optimum in exact arithmetic.

    Args:
        q: ``(n,)`` objective; a_mat: ``(rows, n)`` sparse; b_vec: ``(rows,)``.
        n_zero, n_nonneg: sizes of the zero and nonnegative cones; the rest are
            SOC(3) cones, first entry first.
        z: ``(rows,)`` Clarabel's dual point.
        upper: ``(n,)`` an upper bound of each variable over the feasible set (every
            variable is ≥ 0 by a nonnegative row); ``inf`` where there is none.

    The same certificate bounds every solution with a bounded variable fixed
    (reduced-cost fixing): with ``lo_i ≤ r_i`` (rounding included), the bound counts
    min(0, lo_i) upper_i for x_i, so any feasible x with x_i = upper_i costs at least
    ``bound + max(lo_i, 0) upper_i`` and any with x_i = 0 at least
    ``bound + max(-lo_i, 0) upper_i``.

    Returns:
        ``(bound, lo)``: the bound (``-inf`` when no finite certificate follows from
        ``z``; ``lo`` is then nan) and ``lo (n,)``, a lower bound of each entry of
        the dual residual r = q + A'ẑ.
    """
    z = np.array(z, dtype=float)
    n_var = len(q)
    none = (-np.inf, np.full(n_var, np.nan))
    if not np.isfinite(z).all():
        return none
    nn = slice(n_zero, n_zero + n_nonneg)
    z[nn] = np.maximum(z[nn], 0.0)
    soc = z[n_zero + n_nonneg :].reshape(-1, 3)  # a view: edits reach z
    norm = np.hypot(soc[:, 1], soc[:, 2])
    soc[:, 0] = np.maximum(soc[:, 0], norm * (1.0 + 4 * _EPS))
    a_mat = a_mat.tocsc()  # no copy when already CSC (as built here)
    # the nonzeros as (row, column, value) triplets in column order: every product
    # below is a bincount over them (no sparse-matrix objects built per call)
    cnt = np.diff(a_mat.indptr)
    a_row, a_val = a_mat.indices, a_mat.data
    a_col = np.repeat(np.arange(n_var), cnt)
    free = ~np.isfinite(upper)
    # the rows x_i ≥ 0 come first in the nonnegative cone (b = 0): every column's own
    # row gets the dual 0. That only raises its residual r_i, so it never lowers the
    # bound (min(0, r_i) upper_i uses 0 ≤ x_i ≤ upper_i), and it moves the multiplier
    # of x_i ≥ 0 into r_i, where reduced-cost fixing reads it
    z[n_zero : n_zero + len(q)] = 0.0
    # each unbounded column's residual: scale the cones in its rows (b = 0 there)
    # until q_i + Σ A_ri z_r > 0; an epigraph sits in one cone
    first = n_zero + n_nonneg
    if free.any():
        in_free = free[a_col]
        lin_nz = in_free & (a_row < first)
        con_nz = in_free & (a_row >= first)
        if np.any(b_vec[a_row[con_nz]] != 0.0):
            return none
        prod = a_val * z[a_row]
        other = q + np.bincount(a_col[lin_nz], prod[lin_nz], minlength=n_var)
        neg = -np.bincount(a_col[con_nz], prod[con_nz], minlength=n_var)  # the cones' share
        need = free & (neg > other * (1.0 - 1e-10))
        if np.any(need & (other <= 0.0)):
            return none
        factor = np.where(need, other * (1.0 - 1e-10) / np.where(need, neg, 1.0), 1.0)
        cone_factor = np.ones(len(soc))
        np.minimum.at(cone_factor, (a_row[con_nz] - first) // 3, factor[a_col[con_nz]])
        soc *= cone_factor[:, None]
    prod = a_val * z[a_row]  # after the scaling of the cones
    r = q + np.bincount(a_col, prod, minlength=n_var)
    # γ_k bound of the rounding in each computed r_i = q_i + Σ_r A_ri z_r (any order
    # of the k terms' summation)
    k = cnt + 2
    gamma = k * _EPS / (1.0 - k * _EPS)
    err = gamma * (np.abs(q) + np.bincount(a_col, np.abs(prod), minlength=n_var))
    if np.any(r[free] - err[free] < 0.0):
        return none
    lin = np.where(free, 0.0, np.minimum(0.0, r - err) * np.where(free, 0.0, upper))
    dual = -float(b_vec @ z)
    n_b = len(b_vec) + 2
    dual_err = n_b * _EPS / (1.0 - n_b * _EPS) * float(np.abs(b_vec) @ np.abs(z))
    total = dual + float(np.sum(lin))
    total_err = (len(lin) + 2) * _EPS * (abs(dual) + float(np.abs(lin).sum()))
    return total - dual_err - total_err, r - err


def _csc(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape: tuple[int, int]) -> Any:
    """The CSC matrix of the triplets (no two with the same (row, column), as
    :func:`conic_relaxation` builds them; checked), sorted by column, then row,
    without scipy's COO conversion (a third of a node's set-up time)."""
    from scipy import sparse

    order = np.lexsort((rows, cols))
    r, c = rows[order], cols[order]
    if len(r) > 1 and np.any((np.diff(c) == 0) & (np.diff(r) == 0)):
        raise ValueError("duplicate entries in the relaxation's constraint matrix")
    indptr = np.zeros(shape[1] + 1, np.int64)
    np.cumsum(np.bincount(c, minlength=shape[1]), out=indptr[1:])
    return sparse.csc_matrix((vals[order], r, indptr), shape=shape)


def conic_relaxation(
    opts: SlotOptions,
    allowed: np.ndarray,
    delta_th: float,
    levels: tuple[dict[str, float], ...],
    max_iter: int = 400,
    budget: np.ndarray | None = None,
    time_limit: float | None = None,
) -> "Relaxed":
    """Solve the perspective relaxation of one slot with the options ``allowed``.

    Args:
        opts: the slot's coefficients from :func:`solvers.slot.slot_options`
            (``a (M, N)``, ``b (M, N, N)``, ``c (M,)``, ``e (M,)``, ``lin_loc (M,)``,
            ``lin_off (M, N)``, ``delta (M, N)``).
        allowed: ``(M, 1 + N²)`` bool, column 0 local, then (s, k) at 1 + s N + k.
        delta_th: the similarity threshold δ_th [-]; the program asks
            Σ δ I ≥ M δ_th.
        levels: Clarabel tolerance settings, tried in turn until one ends optimal
            or infeasible.
        max_iter: Clarabel's iteration limit per level.
        budget: ``(N,)`` [J] each UAV's battery left for computing after the slot's
            flight, or None (no battery). A UAV whose budget is below the largest
            computing energy a task could spend there gets the row
            Σ t_e ≤ (ω_E / E_batt) budget over its CPU epigraphs (t_e ≥ e φ²/E is
            (ω_E / E_batt) times the task's computing energy in the perspective
            form, exact on integer y), so the battery binds in the relaxation as
            it does in :func:`solvers.allocate`. A negative budget makes the slot
            infeasible (the flight alone breaks the battery); at 0, no task may
            execute there. Without an energy weight (ω_E = 0) the rows are left
            out, which keeps the bound valid.
        time_limit: [s] for all levels together (Clarabel's own ``time_limit``); a
            level stopped by it still gives its certificate, if any.

    Returns:
        :class:`Relaxed` ``(status, value, y, reduced)``: status ``"optimal"``,
        ``"optimal_inaccurate"``, ``"infeasible"`` (decided by
        :func:`similarity_reachable`) or ``None`` (no level ended with a usable
        certificate: the caller falls back); value a certified lower bound on the
        relaxation's optimum (without the flight term; :func:`certified_costs`,
        within about 1e-9 of it when Clarabel solved to its tolerances); y
        ``(M, 1 + N²)`` the relaxed options (0 where not allowed) and ``reduced``
        ``(M, 1 + N²)`` the certified reduced cost of each allowed option (nan
        elsewhere): every decision that takes option o of MT m costs at least
        ``value + max(reduced, 0)``, every one that does not at least
        ``value + max(-reduced, 0)``; both ``None`` unless solved.
    """
    import clarabel
    from scipy import sparse

    m, cols = allowed.shape
    n = opts.a.shape[1]
    asked = allowed
    if budget is not None:
        budget = np.asarray(budget, float)
        if np.any(budget < 0):  # the flight alone breaks a battery: nothing helps
            return Relaxed("infeasible", np.inf, None, None)
        if np.any(budget == 0):  # no task can execute there at a positive share
            k_of = np.concatenate([[-1], np.tile(np.arange(n), n)])  # executor per column
            allowed = allowed & ~np.isin(k_of, np.flatnonzero(budget == 0))[None, :]
    if not similarity_reachable(opts, allowed, delta_th):  # exact, not a solver status
        return Relaxed("infeasible", np.inf, None, None)
    mt, col = np.nonzero(allowed)  # the options, grouped by MT
    n_w = len(mt)
    off = col > 0
    s = np.where(off, (col - 1) // n, 0)
    k = np.where(off, (col - 1) % n, 0)
    j_off = np.flatnonzero(off)
    j_mig = np.flatnonzero(off & (s != k))
    x_keys, x_of = _pairs(mt[j_off], s[j_off], n)  # uplink share per (MT, serving UAV)
    p_keys, p_of = _pairs(mt[j_off], k[j_off], n)  # CPU share per (MT, executing UAV)
    z_keys, z_of = _pairs(mt[j_mig], s[j_mig], n)  # A2A share per (MT, serving UAV)
    nx, nz, nphi = len(x_keys), len(z_keys), len(p_keys)
    # variable layout: w (options), x, z, φ, then the epigraphs t_a, t_b, t_c, t_e
    v_x = n_w + np.arange(nx)
    v_z = n_w + nx + np.arange(nz)
    v_p = n_w + nx + nz + np.arange(nphi)
    t0 = n_w + nx + nz + nphi
    t_a, t_b = t0 + np.arange(nx), t0 + nx + np.arange(nz)
    t_c, t_e = t0 + nx + nz + np.arange(nphi), t0 + nx + nz + nphi + np.arange(nphi)
    n_var = t0 + nx + nz + 2 * nphi

    q = np.zeros(n_var)
    q[:n_w] = np.where(off, opts.lin_off[mt, s], opts.lin_loc[mt])
    q[t0:] = 1.0

    rows: list[np.ndarray] = []
    cols_: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    b: list[np.ndarray] = []
    row = 0

    def put(r: np.ndarray, c: np.ndarray, v: np.ndarray | float) -> None:
        r = np.asarray(r, np.int64)
        rows.append(r)
        cols_.append(np.asarray(c, np.int64))
        vals.append(np.full(r.shape, v) if np.ndim(v) == 0 else np.asarray(v, float))

    # zero cone: Σ_options y = 1 per MT
    put(mt, np.arange(n_w), 1.0)
    b.append(np.ones(m))
    row += m
    n_zero = m
    # nonnegative cone, s = b - A x >= 0
    put(row + np.arange(n_var), np.arange(n_var), -1.0)  # every variable >= 0
    b.append(np.zeros(n_var))
    row += n_var
    for keys, var in ((x_keys, v_x), (z_keys, v_z), (p_keys, v_p)):  # pools: Σ share <= 1
        put(row + keys % n, var, 1.0)
        b.append(np.ones(n))
        row += n
    for var, of in ((v_x, x_of), (v_p, p_of)):  # x <= I, φ <= E
        put(row + np.arange(len(var)), var, 1.0)
        put(row + of, j_off, -1.0)
        b.append(np.zeros(len(var)))
        row += len(var)
    put(np.full(len(j_off), row), j_off, -opts.delta[mt[j_off], s[j_off]])  # similarity
    b.append(np.array([-m * delta_th]))
    row += 1
    w_en = opts.w_energy
    if budget is not None and w_en > 0:  # batteries that can bind: Σ t_e ≤ w budget
        e_j = opts.e[p_keys // n] / w_en  # [J] at the whole CPU, per (MT, executor)
        k_p = p_keys % n
        most = np.zeros(n)
        np.maximum.at(most, k_p, e_j)
        tight = np.flatnonzero(most > budget)
        for i, uav in enumerate(tight):  # scaled to Σ t_e / (w budget) ≤ 1 (conditioning)
            scale = 1.0 / (w_en * budget[uav])
            put(np.full(int(np.sum(k_p == uav)), row + i), t_e[k_p == uav], scale)
        b.append(np.ones(len(tight)))
        row += len(tight)
    n_nonneg = row - n_zero

    def soc(t: np.ndarray, v: tuple, u: tuple) -> None:
        """(t + v, 2u, t − v) ∈ SOC(3), one cone per entry of the epigraph ``t``;
        ``v`` and ``u`` are linear forms given as (cone of each term, variable,
        coefficient)."""
        nonlocal row
        base = row + 3 * np.arange(len(t))
        put(base, t, -1.0)
        put(base + 2, t, -1.0)
        term, var, coef = v
        put(base[term], var, -coef)
        put(base[term] + 2, var, coef)
        term, var, coef = u
        put(base[term] + 1, var, -2.0 * coef)
        b.append(np.zeros(3 * len(t)))
        row += 3 * len(t)

    sq_a = np.sqrt(opts.a)[mt[j_off], s[j_off]]
    sq_b = np.sqrt(opts.b)[mt[j_mig], s[j_mig], k[j_mig]]
    sq_c = np.sqrt(opts.c)[mt[j_off]]
    sq_e = np.sqrt(opts.e)[p_keys // n]
    own = np.arange  # a share variable is its own cone's v (or u), coefficient 1
    soc(t_a, (own(nx), v_x, 1.0), (x_of, j_off, sq_a))  # a I² / x
    soc(t_b, (own(nz), v_z, 1.0), (z_of, j_mig, sq_b))  # (Σ √b y)² / z
    soc(t_c, (own(nphi), v_p, 1.0), (p_of, j_off, sq_c))  # c E² / φ
    soc(t_e, (p_of, j_off, 1.0), (own(nphi), v_p, sq_e))  # e φ² / E
    n_soc = nx + nz + 2 * nphi

    a_mat = _csc(np.concatenate(rows), np.concatenate(cols_), np.concatenate(vals), (row, n_var))
    p_mat = sparse.csc_matrix((n_var, n_var))
    b_vec = np.concatenate(b)
    cones = [clarabel.ZeroConeT(n_zero), clarabel.NonnegativeConeT(n_nonneg)]
    cones += [clarabel.SecondOrderConeT(3)] * n_soc
    # upper bounds of the variables over the feasible set: options and shares in
    # [0, 1]; the epigraphs have none
    upper = np.full(n_var, np.inf)
    upper[:t0] = 1.0
    # every level's dual point gives a valid bound whatever its status: keep the
    # best, stop at the first level that Clarabel solved to its tolerances
    best: tuple[float, str, Any] | None = None
    start = time.perf_counter()
    for level in levels:
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.max_iter = max_iter
        if time_limit is not None:
            left = time_limit - (time.perf_counter() - start)
            if left <= 0:
                break
            settings.time_limit = left
        for key, val in level.items():
            setattr(settings, key, val)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = clarabel.DefaultSolver(p_mat, q, a_mat, b_vec, cones, settings).solve()
        status = _STATUS.get(str(res.status))
        # the similarity test said feasible: a solver "infeasible" is a numerical failure
        if status in ("optimal", "optimal_inaccurate"):
            z_dual = np.asarray(res.z)
            bound, lo = certified_costs(q, a_mat, b_vec, n_zero, n_nonneg, z_dual, upper)
            if np.isfinite(bound) and (best is None or bound > best[0]):
                best = (bound, status, res, lo)
        if status == "optimal":
            break
    if best is None:
        return Relaxed(None, np.nan, None, None)
    bound, status, res, lo = best
    x = np.asarray(res.x)
    y = np.zeros((m, cols))
    y[mt, col] = x[:n_w]
    reduced = np.where(asked, np.inf, np.nan)  # asked for, yet left out: infeasible
    reduced[mt, col] = lo[:n_w]
    return Relaxed(status, bound, y, reduced)


# -- the relaxation as the solvers call it, and its cvxpy statement ----------------


@lru_cache(maxsize=8)
def relaxation_cvxpy(n: int, m: int) -> tuple[Any, dict[str, Any], dict[str, Any]]:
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


def solve_relaxation(
    sc: Scenario,
    opts: SlotOptions,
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
    cvxpy statement of the same program (:func:`relaxation_cvxpy`) get solved instead, for
    its y, with the bound -inf (uncertified) and no reduced costs, unless
    ``fallback`` is False; status
    ``"failed"`` (bound -inf, y None) when neither gives a solution. ``budget (N,)``
    [J]: the batteries left for computing (:func:`solvers.relaxation.
    conic_relaxation`); ``time_limit`` [s]: Clarabel's, over all its levels.
    """
    if allowed is None:
        allowed = all_options(opts)
    res = conic_relaxation(
        opts, allowed, sc.delta_th, CONIC_LEVELS, budget=budget, time_limit=time_limit
    )
    if res.status is not None:
        return res
    if not fallback:  # under a time limit: cvxpy's first build can take seconds
        return Relaxed("failed", -np.inf, None, None)
    try:
        status, _value, y = solve_relaxation_cvxpy(sc, opts, allowed)
    except RuntimeError:
        return Relaxed("failed", -np.inf, None, None)
    if status == "infeasible":  # the exact test said reachable: numerical, not proof
        return Relaxed("failed", -np.inf, None, None)
    # cvxpy's optimum is not certified (the direct form's is): no bound from it
    return Relaxed(status, -np.inf, y, None)


def solve_relaxation_cvxpy(
    sc: Scenario, opts: SlotOptions, allowed: np.ndarray
) -> tuple[str, float, Any]:
    """The relaxation through cvxpy's DPP problem (the reference form): (status,
    solver's optimum, y); the optimum is as accurate as Clarabel's tolerances, not
    certified."""
    import cvxpy as cp

    n, m = sc.n_uav, sc.n_mt
    prob, v, p = relaxation_cvxpy(n, m)
    p["allowed"].value = allowed[:, 1:].astype(float)
    p["allow_loc"].value = allowed[:, 0].astype(float)
    p["sqrt_a"].value = np.sqrt(opts.a)
    p["sqrt_b"].value = np.sqrt(opts.b).reshape(m, n * n)
    p["sqrt_c"].value = np.sqrt(opts.c)
    p["sqrt_e"].value = np.sqrt(opts.e)
    p["lin_loc"].value = opts.lin_loc
    p["lin_off"].value = opts.lin_off
    p["delta"].value = opts.delta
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
