"""Optimal bandwidth and CPU shares for a fixed offloading/migration pattern.

With positions fixed, SINR and δ are constants (SPEC §10), so for a given pattern the
slot cost C(t) depends on the shares only through

    Σ_m a_m / W_m  +  Σ_m b_m / W^A_m  +  Σ_m (c_m / f_m + e_m f_m²)  + const,

one separate problem per UAV pool (uplink pool of the serving UAV, A2A pool of the
source UAV, CPU of the executing UAV), each under its budget. The coefficients come
from the model's own latency and energy terms (:func:`allocation_coefficients`):

    a_m = ω_L/(T dt) · uplink_latency(u_m, W = 1 Hz, r_{n,m})
    b_m = ω_L/(T dt) · migration_latency(u_m, W^A = 1 Hz, r_{n,e(m)})
    c_m = ω_L/(T dt) · compute_latency(u_m, f = 1 cycle/s)
    e_m = ω_E/E_batt · compute_energy(u_m, f = 1 cycle/s)

Two exact methods:

- ``"kkt"``: the optimality conditions. Bandwidth in closed form,
  W_m = W_n √a_m / Σ √a_j; CPU by a 1-D safeguarded Newton search on the budget
  multiplier μ, each f_m solving 2 e_m f³ + μ f² = c_m. Vectorised over any batch.
- ``"clarabel"``: the same convex program as a parameterised cvxpy problem (DPP),
  built once per (N, M) and re-solved by Clarabel with new parameters.

The returned cost is C(t) evaluated by :func:`uavopt.evaluate_slot` at the resulting
decision; no physics is re-typed here.

About 570 lines: the KKT solution, its battery variant and the Clarabel
cross-check stay together; the tests compare them entry by entry.
"""

import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

import uavopt
from uavopt import Decision, DecisionError, Flight, Scenario, SlotMetrics, State
from uavopt import cost as C
from uavopt.channel import served_links

from .result import CertificateError, checked_bound, relative_gap

__all__ = [
    "Allocation",
    "CertificateError",
    "allocate",
    "allocation_coefficients",
    "allocation_lower_bound",
    "allocation_objective",
    "checked_bound",
    "compute_budget",
    "cpu_kkt",
    "cpu_kkt_battery",
    "cpu_lower_bound",
    "inverse_share_kkt",
]

#: Iteration caps of the KKT searches (they stop earlier at machine precision).
NEWTON_ITERS = 60
#: Bisection steps on the battery multiplier (geometric, stops at a ratio 1 + 1e-13).
BATTERY_ITERS = 200
#: Batteries are met with this relative room (strictly, not only up to rounding).
BATTERY_MARGIN = 1e-12
_EPS = np.finfo(float).eps
#: Objective coefficient of a task alone in a dummy pool (see ``_clarabel_problem``).
DUMMY_COEF = 1e-3
#: Clarabel tolerance levels, tried in turn until one ends "optimal" (the reduced
#: tolerances are Clarabel's defaults; a last "optimal_inaccurate" is still returned).
CLARABEL_LEVELS = tuple(
    {
        "tol_gap_abs": full,
        "tol_gap_rel": full,
        "tol_feas": full,
        "reduced_tol_gap_abs": reduced,
        "reduced_tol_gap_rel": reduced,
        "reduced_tol_feas": reduced,
    }
    for full, reduced in ((1e-10, 5e-5), (1e-9, 5e-5), (1e-8, 5e-5))
)


@dataclass(frozen=True)
class Allocation:
    """Optimal shares of one pattern (batch shape ``(...)``).

    Attributes:
        bw, bw_mig, cpu: ``(..., M)`` [Hz, Hz, cycles/s] (0 where unused).
        cost: ``(...)`` C(t) of the slot at these shares (and the given flight).
        decision: the complete :class:`uavopt.Decision`.
        multiplier: ``(..., N)`` the CPU budget multiplier μ of each UAV (in the
            normalised units of :func:`cpu_kkt`; 0 where the budget is slack).
        metrics: the :class:`uavopt.SlotMetrics` of ``decision`` (``cost`` is
            ``metrics.cost``).
        battery_multiplier: ``(..., N)`` the battery multiplier ν of each UAV
            (:func:`cpu_kkt_battery`; 0 where the battery is slack; None for
            ``"clarabel"``).
        lower: ``(...)`` a certified lower bound on C(t) over every choice of shares
            for this pattern and flight (:func:`allocation_lower_bound`; ``inf``
            where the flight alone empties a battery; None for ``"clarabel"``).
    """

    bw: np.ndarray
    bw_mig: np.ndarray
    cpu: np.ndarray
    cost: np.ndarray
    decision: Decision
    multiplier: np.ndarray
    metrics: SlotMetrics
    battery_multiplier: np.ndarray | None = None
    lower: np.ndarray | None = None

    @property
    def bound(self) -> np.ndarray | None:
        """``lower`` under the result protocol's name (:mod:`solvers.result`)."""
        return self.lower

    @property
    def gap(self) -> np.ndarray | None:
        """``(...)`` (cost - bound) / |cost| per entry (None without a bound)."""
        if self.lower is None:
            return None
        return relative_gap(self.cost, self.lower, check=False, what="allocation bound")


def _pattern(sc: Scenario, offload: Any, migrate: Any) -> tuple[np.ndarray, ...]:
    offload = np.asarray(offload)
    migrate = np.asarray(migrate)
    if offload.shape != migrate.shape or offload.shape[-1:] != (sc.n_mt,):
        raise DecisionError(
            f"offload and migrate must both have shape (..., n_mt={sc.n_mt}), got "
            f"{offload.shape} and {migrate.shape}"
        )
    for name, arr in (("offload", offload), ("migrate", migrate)):
        if not np.issubdtype(arr.dtype, np.integer):
            raise DecisionError(f"{name} must hold integers, got dtype {arr.dtype}")
        if arr.size and (arr.min() < -1 or arr.max() >= sc.n_uav):
            raise DecisionError(f"{name} must lie in [-1, {sc.n_uav - 1}]")
    off = offload >= 0
    migrated = off & (migrate >= 0)
    exe = np.where(migrated, migrate, offload)
    return offload, migrate, off, migrated, exe


def allocation_coefficients(
    sc: Scenario, state: State, offload: Any, migrate: Any
) -> dict[str, np.ndarray]:
    """The coefficients a, b, c, e ``(..., M)`` of the allocation problem (module doc)
    and the owners of each task in the three pools, from the model's own terms.

    Returns a dict with ``a, b, c, e`` (0 where a task does not use the pool),
    ``e_j`` [J] (the task's computing energy at the whole CPU of a UAV) and
    ``serv, src, exe`` (owner UAV of each task in the uplink, A2A and CPU pools,
    -1 where unused).
    """
    offload, _migrate, off, migrated, exe = _pattern(sc, offload, migrate)
    s_idx = np.where(off, offload, 0)
    _cov, sinr, _link, sinr_a2a = served_links(
        sc, state.uav_pos, state.mt_pos, s_idx, np.where(off, exe, 0)
    )
    u = np.asarray(state.task_bits, float)
    w_lat, w_en, _w_sim = C.cost_weights(sc)
    one = np.ones_like(u)
    with np.errstate(divide="ignore", invalid="ignore"):
        b = w_lat * C.migration_latency(sc, u, one, np.where(migrated, sinr_a2a, 1.0))
    return {
        "a": np.where(off, w_lat * C.uplink_latency(sc, u, one, sinr), 0.0),
        "b": np.where(migrated, b, 0.0),
        "c": np.where(off, w_lat * C.compute_latency(sc, u, one), 0.0),
        "e": np.where(off, w_en * C.compute_energy(sc, u, one), 0.0),
        "e_j": np.where(off, C.compute_energy(sc, u, one) * sc.f_uav**2, 0.0),
        "serv": np.where(off, offload, -1),
        "src": np.where(migrated, offload, -1),
        "exe": np.where(off, exe, -1),
    }


def compute_budget(sc: Scenario, state: State, flight: Flight) -> np.ndarray:
    """``(..., N)`` [J] the battery each UAV has left for computing in this slot: its
    battery less the slot's flight energy dt P(v) (SPEC §8)."""
    speed = np.asarray(flight[0], float)
    return np.asarray(state.battery, float) - sc.dt * C.propulsion_power(sc, speed)


def allocation_objective(
    coef: dict[str, np.ndarray], bw: np.ndarray, bw_mig: np.ndarray, cpu: np.ndarray
) -> np.ndarray:
    """Σ a/W + Σ b/W^A + Σ (c/f + e f²) over the tasks using each pool, ``(...)``:
    the part of C(t) that the shares change."""
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = (
            np.where(coef["serv"] >= 0, coef["a"] / bw, 0.0)
            + np.where(coef["src"] >= 0, coef["b"] / bw_mig, 0.0)
            + np.where(coef["exe"] >= 0, coef["c"] / cpu + coef["e"] * cpu**2, 0.0)
        )
    return terms.sum(axis=-1)


#: Share of its pool given to a task whose coefficient is 0 (see inverse_share_kkt).
ZERO_COEF_SHARE = 1e-9


def _groups(owner: np.ndarray, n: int) -> np.ndarray:
    """``(..., N, M)`` 0/1 membership of each task in each UAV's pool."""
    return (owner[..., None, :] == np.arange(n)[:, None]).astype(float)


def _per_pool(g: np.ndarray, x_m: np.ndarray) -> np.ndarray:
    """Σ over each pool's tasks: ``(..., N, M), (..., M) -> (..., N)``."""
    return np.einsum("...nm,...m->...n", g, x_m)


def _per_task(g: np.ndarray, x_k: np.ndarray) -> np.ndarray:
    """Each task's pool value: ``(..., N, M), (..., N) -> (..., M)`` (0 outside pools)."""
    return np.einsum("...nm,...n->...m", g, x_k)


def inverse_share_kkt(coef: np.ndarray, owner: np.ndarray, n: int, pool: float) -> np.ndarray:
    """argmin Σ_m coef_m / x_m s.t. Σ_{m in pool k} x_m ≤ pool, for every pool k.

    KKT: x_m = pool √coef_m / Σ_j √coef_j within each pool. ``(..., M) -> (..., M)``.

    A task with coef 0 (a link of infinite SINR: two UAVs at one point) needs only
    some positive share, and the infimum is not attained at any; it gets
    :data:`ZERO_COEF_SHARE` of the pool and the others share the rest as above (a
    pool of such tasks alone is split equally), so every used share is positive
    and the objective is within a relative 1e-9 of the infimum.
    """
    root = np.sqrt(coef)
    g = _groups(owner, n)
    used = owner >= 0
    per_task = _per_task(g, _per_pool(g, root))
    zero = used & (root == 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.where(used & (per_task > 0), pool * root / per_task, 0.0)
        if zero.any():  # rare: the pools holding a zero-coefficient task
            n_zero = _per_task(g, _per_pool(g, zero.astype(float)))
            n_used = _per_task(g, _per_pool(g, used.astype(float)))
            mixed = np.where(zero, ZERO_COEF_SHARE * pool, (1 - ZERO_COEF_SHARE * n_zero) * x)
            x = np.where(used, np.where(per_task > 0, mixed, pool / n_used), 0.0)
    return x


def _cubic_root(c: np.ndarray, e: np.ndarray, mu: np.ndarray, start: np.ndarray | None = None):
    """The positive root φ of 2 e φ³ + μ φ² - c = 0 (c > 0, e ≥ 0, μ > 0).

    Newton from an upper bound (``start``, or min(√(c/μ), (c/2e)^(1/3))): the cubic
    is convex and increasing for φ > 0, so the iterates decrease monotonically to the
    root; they stop once every step is below 1e-15 of φ.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.minimum(np.sqrt(c / mu), np.cbrt(c / (2.0 * e)))
    phi = bound if start is None else np.minimum(start, bound)
    for _ in range(NEWTON_ITERS):
        p = (2.0 * e * phi + mu) * phi * phi - c
        dp = (6.0 * e * phi + 2.0 * mu) * phi
        step = p / dp
        phi = phi - step
        if np.all(np.abs(step) <= 1e-15 * phi):
            break
    return phi


def cpu_kkt(c: np.ndarray, e: np.ndarray, owner: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """argmin Σ (c_m/φ_m + e_m φ_m²) s.t. Σ_{m in pool k} φ_m ≤ 1 (CPU as a fraction).

    Stationarity: c/φ² - 2eφ = μ_k ≥ 0 for every task of pool k, with μ_k = 0 unless
    the budget binds. μ_k is found by a safeguarded Newton search on Σ φ(μ) = 1,
    bracketed by 0 and the latency-only multiplier (Σ√c)², vectorised over the batch
    and the pools; it stops when every binding budget holds to 1e-14.

    Returns (φ ``(..., M)``, μ ``(..., N)``).
    """
    g = _groups(owner, n)  # (..., N, M)
    used = owner >= 0
    c_t = np.where(used, c, 1.0)  # unused tasks: any positive numbers, masked below
    e_t = np.where(used, e, 0.0)

    with np.errstate(divide="ignore"):
        free = np.where(e_t > 0, np.cbrt(c_t / (2.0 * np.where(e_t > 0, e_t, 1.0))), np.inf)
    binds = _per_pool(g, np.where(used, free, 0.0)) > 1.0  # the free optimum breaks the budget
    hi = _per_pool(g, np.where(used, np.sqrt(c_t), 0.0)) ** 2  # Σ φ(hi) ≤ 1
    lo = np.zeros_like(hi)
    mu = np.where(binds, hi, 1.0)
    phi = None
    for _ in range(NEWTON_ITERS):
        mt = _per_task(g, mu) + ~used  # unused tasks get μ = 1: a finite root, masked later
        phi = _cubic_root(c_t, e_t, mt, phi)
        phi_u = np.where(used, phi, 0.0)
        s = _per_pool(g, phi_u) - 1.0
        active = binds & (np.abs(s) > 1e-14)  # converged pools stay where they are
        if not active.any():
            break
        ds = -_per_pool(g, phi_u / (6.0 * e_t * phi + 2.0 * mt))
        lo = np.where(s > 0, mu, lo)
        hi = np.where(s < 0, mu, hi)
        newton = mu - s / np.where(ds < 0, ds, -1.0)
        mu_new = np.where((newton >= lo) & (newton <= hi), newton, 0.5 * (lo + hi))
        mu = np.where(active, mu_new, mu)  # the last φ warm-starts the next roots
    binds_task = _per_task(g, binds.astype(float)) > 0
    phi = np.where(used, np.where(binds_task, phi, free), 0.0)
    return phi, np.where(binds, mu, 0.0)


def cpu_kkt_battery(
    c: np.ndarray,
    e: np.ndarray,
    e_j: np.ndarray,
    owner: np.ndarray,
    n: int,
    budget: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """:func:`cpu_kkt` with each UAV's battery as a constraint (SPEC §8-9):
    argmin Σ (c_m/φ_m + e_m φ_m²) s.t. Σ_{m in pool k} φ_m ≤ 1 and
    Σ_{m in pool k} e_j,m φ_m² ≤ budget_k.

    ``e_j (..., M)`` [J] is each task's computing energy at the whole CPU (φ = 1),
    ``budget (..., N)`` [J] the battery left for computing after the slot's flight.
    Stationarity adds ν_k ≥ 0: c/φ² = 2 (e + ν_k e_j) φ + μ_k, so for a fixed ν the
    problem is :func:`cpu_kkt` with e + ν e_j, and its energy falls as ν grows. ν_k
    is found by a geometric bisection between 0 and an explicit upper bound (the
    energy of the roots φ = (c / 2ν e_j)^(1/3), which exceed the constrained ones, is
    at most budget_k there); the returned φ is the feasible end, within a relative
    1e-13 of ν. Pools whose budget is ≤ 0 (the flight alone breaks the battery) keep
    the shares of :func:`cpu_kkt`: no share can help.

    Returns (φ ``(..., M)``, μ ``(..., N)``, ν ``(..., N)`` [1/J, in the units of e]).
    """
    phi, mu = cpu_kkt(c, e, owner, n)
    g = _groups(owner, n)
    used = owner >= 0
    e_j = np.where(used, e_j, 0.0)
    budget = np.asarray(budget, float) * (1.0 - BATTERY_MARGIN)  # met strictly
    energy = _per_pool(g, e_j * phi * phi)
    binds = (energy > budget) & (budget > 0)
    nu = np.zeros_like(energy)
    if not binds.any():
        return phi, mu, nu
    with np.errstate(divide="ignore", invalid="ignore"):
        term = np.where(used & (e_j > 0), np.cbrt(e_j) * np.cbrt(0.5 * c) ** 2, 0.0)
        hi = np.where(binds, (_per_pool(g, term) / np.where(binds, budget, 1.0)) ** 1.5, 1.0)
    hi = np.maximum(2.0 * hi, 1e-300)  # feasible with room for rounding
    lo = hi * 1e-40
    best_phi, best_mu = phi, mu
    for it in range(BATTERY_ITERS + 1):
        last = it == BATTERY_ITERS or bool(np.all(~binds | (hi <= lo * (1 + 1e-13))))
        nu_try = np.where(binds, hi if last else np.sqrt(lo * hi), 0.0)
        p_t, m_t = cpu_kkt(c, e + _per_task(g, nu_try) * e_j, owner, n)
        if last:
            best_phi = np.where(_per_task(g, binds.astype(float)) > 0, p_t, phi)
            best_mu = np.where(binds, m_t, mu)
            nu = nu_try
            break
        over = _per_pool(g, e_j * p_t * p_t) > budget
        lo = np.where(binds & over, nu_try, lo)
        hi = np.where(binds & ~over, nu_try, hi)
    return best_phi, best_mu, nu


def allocation_lower_bound(
    sc: Scenario,
    coef: dict[str, np.ndarray],
    phi: np.ndarray,
    mu: np.ndarray,
    nu: np.ndarray,
    budget: np.ndarray,
) -> np.ndarray:
    """``(...)`` a lower bound on the allocation objective (:func:`allocation_objective`)
    over every feasible choice of shares, valid for any multipliers: weak duality.

    Uplink and A2A pools: the dual function at λ = (Σ √a / W)², 2 √λ Σ √a - λ W
    (= the optimum (Σ √a)² / W). CPU pools, in the units of :func:`cpu_kkt`
    (c/φ + e φ², Σ φ ≤ 1, Σ e_j φ² ≤ budget) with μ ``(..., N)`` and ν ``(..., N)``
    ≥ 0: g = Σ_m min_φ [c/φ + (e + ν e_j) φ² + μ φ] - μ - ν budget, each inner
    minimum bounded below in closed form by splitting c = t c + (1 - t) c,
    2 √(t c μ) + 3 ((1 - t) c / 2)^(2/3) (e + ν e_j)^(1/3) (AM-GM on each half),
    with t = μ φ² / c from the given shares ``phi`` (tight at the exact KKT point,
    valid for any t in [0, 1]). A pool whose budget is < 0 gives ``inf`` (no
    shares meet the battery), as does one at 0 with a task to execute.
    """
    n = sc.n_uav
    total = np.zeros(np.shape(coef["a"])[:-1])
    for key, owner, pool in (("a", "serv", sc.bw_uav), ("b", "src", sc.bw_a2a)):
        g = _groups(coef[owner], n)
        root = _per_pool(g, np.sqrt(np.where(coef[owner] >= 0, coef[key], 0.0)))
        lam = (root / pool) ** 2
        total = total + np.sum(2.0 * np.sqrt(lam) * root - lam * pool, axis=-1)
    c_n, e_n = coef["c"] / sc.f_uav, coef["e"] * sc.f_uav**2
    return total + cpu_lower_bound(c_n, e_n, coef["e_j"], coef["exe"], n, phi, mu, nu, budget)


def cpu_lower_bound(
    c: np.ndarray,
    e: np.ndarray,
    e_j: np.ndarray,
    owner: np.ndarray,
    n: int,
    phi: np.ndarray,
    mu: np.ndarray,
    nu: np.ndarray,
    budget: np.ndarray,
) -> np.ndarray:
    """The CPU pools' part of :func:`allocation_lower_bound` ``(...)``, in the units
    of :func:`cpu_kkt` (``c``, ``e`` ``(..., M)`` per unit share, ``e_j`` [J] at the
    whole CPU; ``owner (..., M)`` each task's pool in ``range(n)`` or -1; ``mu``,
    ``nu``, ``budget`` ``(..., n)``): weak duality, valid for any multipliers ≥ 0."""
    g = _groups(owner, n)
    used = owner >= 0
    c = np.where(used, c, 0.0)
    e_eff = np.where(used, e + _per_task(g, nu) * e_j, 0.0)
    mu_t = _per_task(g, mu)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(c > 0, mu_t * phi * phi / np.where(c > 0, c, 1.0), 0.0), 0.0, 1.0)
    inner = 2.0 * np.sqrt(t * c * mu_t) + 3.0 * np.cbrt(0.5 * (1.0 - t) * c) ** 2 * np.cbrt(e_eff)
    total = np.sum(np.where(used, inner, 0.0), axis=-1)
    total = total - np.sum(mu, axis=-1) - np.sum(nu * np.maximum(budget, 0.0), axis=-1)
    busy = _per_pool(g, used.astype(float)) > 0
    broken = np.any(budget < 0, axis=-1) | np.any((budget <= 0) & busy, axis=-1)
    return np.where(broken, np.inf, total)


@lru_cache(maxsize=16)
def _clarabel_problem(n: int, m: int) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    """The DPP problem for N UAVs and M tasks, built once and re-solved.

    Variables are shares as fractions of each pool; a task outside a pool sits alone
    in a dummy pool of its own (row N + m) with a small coefficient, which keeps every
    variable positive without touching the real pools or swamping their objective.
    """
    import cvxpy as cp

    v = {k: cp.Variable(m, pos=True, name=k) for k in ("up", "mig", "cpu")}
    p = {
        "A_up": cp.Parameter((n + m, m), nonneg=True),
        "A_mig": cp.Parameter((n + m, m), nonneg=True),
        "A_cpu": cp.Parameter((n + m, m), nonneg=True),
        "a": cp.Parameter(m, nonneg=True),
        "b": cp.Parameter(m, nonneg=True),
        "c": cp.Parameter(m, nonneg=True),
        "e": cp.Parameter(m, nonneg=True),
        # each UAV's battery: row k holds e_j / budget_k of its tasks (0 rows: none)
        "A_batt": cp.Parameter((n, m), nonneg=True),
    }
    objective = (
        cp.sum(cp.multiply(p["a"], cp.inv_pos(v["up"])))
        + cp.sum(cp.multiply(p["b"], cp.inv_pos(v["mig"])))
        + cp.sum(cp.multiply(p["c"], cp.inv_pos(v["cpu"])))
        + cp.sum(cp.multiply(p["e"], cp.square(v["cpu"])))
    )
    cons = [
        p["A_up"] @ v["up"] <= 1,
        p["A_mig"] @ v["mig"] <= 1,
        p["A_cpu"] @ v["cpu"] <= 1,
        p["A_batt"] @ cp.square(v["cpu"]) <= 1,
    ]
    prob = cp.Problem(cp.Minimize(objective), cons)
    assert prob.is_dpp()
    return prob, v, p


def _solve_clarabel(
    sc: Scenario, coef: dict[str, np.ndarray], budget: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One unbatched instance through the cached DPP problem; ``budget (N,)`` [J] the
    battery left for computing (:func:`compute_budget`)."""
    n, m = sc.n_uav, sc.n_mt
    prob, v, p = _clarabel_problem(n, m)

    def member(owner: np.ndarray) -> np.ndarray:
        a = np.zeros((n + m, m))
        a[np.where(owner >= 0, owner, n + np.arange(m)), np.arange(m)] = 1.0
        return a

    pools = {"a": sc.bw_uav, "b": sc.bw_a2a, "c": sc.f_uav}
    owners = {"a": coef["serv"], "b": coef["src"], "c": coef["exe"]}
    # normalised units: x = pool · ξ, so a/x = (a/pool)/ξ and e f² = e pool² φ²
    vals = {k: coef[k] / pools[k] for k in "abc"}
    vals["e"] = coef["e"] * sc.f_uav**2
    # Each pool is a separate problem, so scaling a pool's coefficients by a positive
    # constant keeps its argmin; scale every pool to O(1) for the conic solver.
    for k in "abc":
        own = owners[k]
        ref = vals[k] + (vals["e"] if k == "c" else 0.0)
        for pool in range(n):
            sel = own == pool
            if sel.any():
                scale = float(ref[sel].max())
                vals[k][sel] /= scale
                if k == "c":
                    vals["e"][sel] /= scale
        vals[k] = np.where(own >= 0, vals[k], DUMMY_COEF)  # a task alone in a dummy pool
    vals["e"] = np.where(owners["c"] >= 0, vals["e"], 0.0)
    for k in "abce":
        p[k].value = vals[k]
    p["A_up"].value = member(coef["serv"])
    p["A_mig"].value = member(coef["src"])
    p["A_cpu"].value = member(coef["exe"])
    batt = np.zeros((n, m))
    for k in range(n):
        sel = coef["exe"] == k
        if budget[k] > 0 and sel.any():  # a budget ≤ 0 cannot be helped (as in the KKT)
            batt[k, sel] = coef["e_j"][sel] / (budget[k] * (1.0 - BATTERY_MARGIN))
    p["A_batt"].value = batt
    # Tight tolerances first; when Clarabel cannot reach them (it stops for lack of
    # progress, cvxpy raises) the next, looser level is tried. "optimal_inaccurate"
    # (Clarabel's AlmostSolved) means the level's reduced tolerances were met.
    import cvxpy as cp

    for level in CLARABEL_LEVELS:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the status is checked below
                prob.solve(solver="CLARABEL", max_iter=400, **level)
        except cp.error.SolverError:
            continue
        if prob.status == "optimal":
            break
    if prob.status not in ("optimal", "optimal_inaccurate"):
        raise RuntimeError(f"Clarabel returned status {prob.status!r}")

    def feasible(frac: np.ndarray, owner: np.ndarray, pool: float) -> np.ndarray:
        # Clarabel meets a budget to its feasibility tolerance (~1e-9 over); scale
        # such a pool down onto its budget so the decision is feasible as returned.
        x = np.where(owner >= 0, np.maximum(frac, 0.0), 0.0)
        for k in range(n):
            sel = owner == k
            total = x[sel].sum()
            if total > 1.0:
                x[sel] /= total
        return pool * x

    cpu = feasible(v["cpu"].value, coef["exe"], sc.f_uav) / sc.f_uav
    for k in range(n):  # the battery to the same tolerance: scale the CPU down onto it
        sel = coef["exe"] == k
        used = float(np.sum(coef["e_j"][sel] * cpu[sel] ** 2))
        room = budget[k] * (1.0 - BATTERY_MARGIN)
        if budget[k] > 0 and used > room:
            cpu[sel] *= np.sqrt(room / used)
    return (
        feasible(v["up"].value, coef["serv"], sc.bw_uav),
        feasible(v["mig"].value, coef["src"], sc.bw_a2a),
        sc.f_uav * cpu,
    )


def allocate(
    sc: Scenario,
    state: State,
    offload: Any,
    migrate: Any,
    method: str = "kkt",
    flight: Flight | None = None,
) -> Allocation:
    """Optimal ``bw``, ``bw_mig``, ``cpu`` and the slot cost C(t) of a pattern.

    Args:
        sc: the scenario.
        state: the slot's state (numpy, any batch shape for ``"kkt"``).
        offload, migrate: ``(..., M)`` int patterns (-1 local / no migration).
        method: ``"kkt"`` (exact, vectorised) or ``"clarabel"`` (cvxpy DPP, loops
            over batch entries).
        flight: :class:`uavopt.Flight` (speed, heading, pitch) ``(..., N)``; default
            hover. It only enters the reported cost (flight energy), not the shares.

    Raises:
        DecisionError: a malformed pattern, or one that breaks coverage or links.
    """
    if method not in ("kkt", "clarabel"):
        raise ValueError(f"method must be 'kkt' or 'clarabel', got {method!r}")
    offload, migrate, _off, _mig, _exe = _pattern(sc, offload, migrate)
    coef = allocation_coefficients(sc, state, offload, migrate)
    n = sc.n_uav
    if flight is None:
        flight = uavopt.policies.hover(sc, state)
    budget = compute_budget(sc, state, flight)
    if method == "kkt":
        bw = inverse_share_kkt(coef["a"], coef["serv"], n, sc.bw_uav)
        bw_mig = inverse_share_kkt(coef["b"], coef["src"], n, sc.bw_a2a)
        c_n = coef["c"] / sc.f_uav
        e_n = coef["e"] * sc.f_uav**2
        phi, mu, nu = cpu_kkt_battery(c_n, e_n, coef["e_j"], coef["exe"], n, budget)
        cpu = sc.f_uav * phi
    else:
        batch = offload.shape[:-1]
        out = np.zeros((3, *batch, sc.n_mt))
        for idx in np.ndindex(*batch):
            one = {k: v[idx] for k, v in coef.items()}
            out[(slice(None), *idx)] = _solve_clarabel(sc, one, budget[idx])
        bw, bw_mig, cpu = out
        mu = np.full((*batch, n), np.nan)
        nu = None
    speed, heading, pitch = (np.asarray(f, float) for f in flight)
    decision = Decision(offload, migrate, bw, bw_mig, cpu, speed, heading, pitch)
    metrics = uavopt.evaluate_slot(sc, state, decision)
    broken = {
        k: int(metrics.violations[k].sum())
        for k in ("offload_coverage", "migrate_local", "migrate_link")
        if metrics.violations[k].sum()
    }
    if broken:
        raise DecisionError(f"the pattern breaks constraints: {broken}")
    if nu is None:
        return Allocation(bw, bw_mig, cpu, metrics.cost, decision, mu, metrics)
    dual = allocation_lower_bound(sc, coef, phi, mu, nu, budget)
    f_hat = allocation_objective(coef, bw, bw_mig, cpu)
    # C(t) = (terms the shares do not change) + the allocation objective; the rounding
    # of these sums (a few hundred terms at most) is far below 1e-12 of them. Where no
    # shares meet a battery (dual = inf: a UAV with 0 J left for computing that has a
    # task to execute) the bound is inf, not inf - 1e-12 · inf = NaN.
    none = np.isposinf(dual)
    with np.errstate(invalid="ignore"):
        finite = np.where(none, 0.0, dual)
        lower = metrics.cost - f_hat + finite
        lower = lower - 1e-12 * (np.abs(metrics.cost) + np.abs(f_hat) + np.abs(finite))
    lower = checked_bound(np.where(none, np.inf, lower), "allocation pattern bound")
    return Allocation(bw, bw_mig, cpu, metrics.cost, decision, mu, metrics, nu, lower)
