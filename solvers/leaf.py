"""The exact solution of a serving-fixed node of the slot search, by its pools.

Once every MT's serving is fixed (local, or the UAV that receives its task), δ(t), the
uplink pools and every term of C(t) but two are the same for all the node's patterns:
what the execution choices change is the A2A pools (each serving UAV's migrations)
and the CPU pools (each executing UAV's tasks). C(t) is a sum (SPEC §7-8), and the
exact shares of a pool depend on that pool's tasks alone (:mod:`solvers.allocation`),
so a pattern's C(t) and its weak-duality bound are

    F + Σ_n (Σ_{m migrated from n} √b_{m,n,k_m})² / W^A + Σ_k CPU_k(S_k)

with S_k the tasks executed at k. :func:`leaf_best` computes CPU_k and its bound once
for every subset of the tasks that may execute at k (2^|L_k| pools, not the
∏_m |K_m| patterns), adds the A2A pools in closed form, and completes exactly
(:func:`solvers.allocate`) the patterns within a rounding margin of the least value,
so its optimum is :func:`solvers.enumeration.enumerate_best`'s and its bound is at
most that one's. The constant F is read off one exactly completed pattern.

The patterns are evaluated as two halves of the MTs (:class:`_Grid`): each half's
patterns are listed once with their subset codes and A2A roots, and the grid of
pairs is read in blocks, so a leaf of 3^14 patterns takes about 50 ms and never holds
its whole grid. Its least bound is the least value less each CPU table's largest
gap between value and bound (one pass over the grid, not two).
"""

import math

import numpy as np

from uavopt import Decision, Flight, Scenario, State

from .allocation import (
    BATTERY_MARGIN,
    allocate,
    allocation_coefficients,
    checked_bound,
    compute_budget,
    cpu_kkt,
    cpu_kkt_battery,
    cpu_lower_bound,
)
from .enumeration import enumerate_best
from .rounding import meets
from .slot_problem import SlotOptions

__all__ = [
    "FULL_TABLE_MTS",
    "LEAF_MARGIN",
    "LEAF_TABLE_CELLS",
    "LeafTables",
    "leaf_best",
    "serving_of",
]

#: Relative margin (of the terms' sizes) within which a pattern's value by the pools
#: is taken as tied with the least and completed exactly, and by which the bound is
#: lowered: the pools' sums and the exact completion's differ only by rounding,
#: about 1e-16 of them.
LEAF_MARGIN = 1e-11
#: Slots of at most this many MTs tabulate every UAV's CPU pool over every subset of
#: the MTs once per search (2^M entries a UAV); larger ones tabulate per leaf.
FULL_TABLE_MTS = 14
#: Beyond :data:`FULL_TABLE_MTS`, the search lists a leaf only where its CPU tables
#: (2^(tasks that may execute at k) rows of M entries for every UAV k) hold at most
#: this many entries (about 16 MB an array).
LEAF_TABLE_CELLS = 2**21


def serving_of(region: np.ndarray, n: int) -> np.ndarray | None:
    """``(M,)`` the serving UAV of each MT (-1 local) when ``region (M, 1 + N²)``
    fixes it, else None."""
    cols = [np.flatnonzero(row) for row in region]
    serv = np.empty(len(cols), np.int64)
    for m, c in enumerate(cols):
        if c.size == 0:
            return None
        if c[0] == 0:
            if c.size > 1:
                return None
            serv[m] = -1
            continue
        s = (c - 1) // n
        if (s != s[0]).any():
            return None
        serv[m] = s[0]
    return serv


def _cpu_tables(sc: Scenario, coef: dict, budget: np.ndarray, tasks_at: list) -> list:
    """Per executor k: (values, bounds) ``(2^|L_k|,)`` of its CPU pool for every
    subset of its eligible tasks ``tasks_at[k]`` (bit j: the j-th of them).

    A pool depends on its tasks and its UAV's battery alone (a task's coefficients
    are the same on every UAV), so each distinct task list is solved once, as pools
    of one UAV, without the batteries; a UAV whose battery one of those subsets
    could break has its subsets solved again with it (:func:`cpu_kkt_battery`)."""
    m = sc.n_mt
    c_n, e_n = coef["c"] / sc.f_uav, coef["e"] * sc.f_uav**2  # per unit share of a CPU
    e_j = coef["e_j"]
    out: list = [None] * len(tasks_at)
    lists: dict[bytes, list[int]] = {}
    for k, tasks in enumerate(tasks_at):
        lists.setdefault(np.asarray(tasks, np.int64).tobytes(), []).append(k)
    for ks in lists.values():
        tasks = tasks_at[ks[0]]
        size = 1 << len(tasks)
        codes = np.arange(size)
        exe = np.full((size, m), -1)
        for bit, t in enumerate(tasks):
            exe[:, t] = np.where((codes >> bit) & 1 == 1, 0, -1)
        member = exe >= 0
        cs, es, ejs = (np.broadcast_to(x, (size, m)) for x in (c_n, e_n, e_j))
        phi0, mu0 = cpu_kkt(cs, es, exe, 1)
        energy = np.where(member, ejs * phi0 * phi0, 0.0).sum(axis=1)
        for k in ks:
            bud = np.full((size, 1), float(budget[k]))
            room = float(budget[k]) * (1.0 - 2.0 * BATTERY_MARGIN)
            if budget[k] > 0 and np.all(energy <= room):  # no subset meets the battery
                phi, mu, nu = phi0, mu0, np.zeros_like(mu0)
            else:
                phi, mu, nu = cpu_kkt_battery(cs, es, ejs, exe, 1, bud)
            with np.errstate(divide="ignore", invalid="ignore"):
                value = np.where(member, cs / phi + es * phi * phi, 0.0).sum(axis=1)
            bound = cpu_lower_bound(cs, es, ejs, exe, 1, phi, mu, nu, bud)
            out[k] = (value, checked_bound(bound, "leaf: CPU pool bounds"))
    return out


class LeafTables:
    """What every serving-fixed node of one slot shares: the batteries left for
    computing, the tasks' CPU coefficients and, for slots of at most
    :data:`FULL_TABLE_MTS` MTs, every UAV's CPU pool over every subset of the MTs
    (2^M entries each, computed once at the first leaf)."""

    def __init__(self, sc: Scenario, state: State, flight: Flight) -> None:
        self.sc, self.state, self.flight = sc, state, flight
        self.budget = compute_budget(sc, state, flight)
        self._coef: dict | None = None
        self.full: list | None = None

    @property
    def coef(self) -> dict:
        """The tasks' CPU coefficients ``c``, ``e``, ``e_j`` ``(M,)`` (a task's own,
        the same on any UAV), computed at the first leaf."""
        if self._coef is None:
            m = self.sc.n_mt
            zero, none = np.zeros(m, np.int64), np.full(m, -1, np.int64)
            c = allocation_coefficients(self.sc, self.state, zero, none)
            self._coef = {key: c[key] for key in ("c", "e", "e_j")}
        return self._coef

    def pools(self, tasks_at: list) -> tuple[list, list]:
        """Per UAV k: (values, bounds) of its CPU pool indexed by a subset code and
        each MT's bit in that code (-1 outside ``tasks_at[k]``)."""
        n, m = self.sc.n_uav, self.sc.n_mt
        if m <= FULL_TABLE_MTS:
            if self.full is None:
                every = [np.arange(m)] * n
                self.full = _cpu_tables(self.sc, self.coef, self.budget, every)
            bits = [np.where(np.isin(np.arange(m), t), np.arange(m), -1) for t in tasks_at]
            return self.full, bits
        bits = []
        for t in tasks_at:
            b = np.full(m, -1)
            b[t] = np.arange(len(t))
            bits.append(b)
        return _cpu_tables(self.sc, self.coef, self.budget, tasks_at), bits


def leaf_best(
    sc: Scenario,
    state: State,
    flight: Flight,
    opts: SlotOptions,
    region: np.ndarray,
    tables: LeafTables | None = None,
) -> tuple[float, Decision | None, int, float]:
    """:func:`solvers.enumeration.enumerate_best` on a serving-fixed ``region``
    ``(M, 1 + N²)`` bool, by its pools (module docstring): (best C(t) meeting δ_th
    and the batteries, its decision, patterns, certified bound; inf/None/inf when
    none reaches δ_th). ``tables``: the slot's :class:`LeafTables`, shared by the
    leaves of one search. Falls back to :func:`enumerate_best` where ``region`` does
    not fix the serving or a battery is empty before computing (the pools are then
    not separable by their budgets alone). Memory and time grow with the patterns
    (about 100 bytes each): the search lists at most ``leaf_patterns`` this way.

    Raises:
        solvers.allocation.CertificateError: a pool's bound is NaN.
    """
    n, m = sc.n_uav, sc.n_mt
    serv = serving_of(region, n)
    if serv is None:
        return enumerate_best(sc, state, flight, opts=opts, allowed=region)
    tables = LeafTables(sc, state, flight) if tables is None else tables
    if (tables.budget <= 0).any():
        return enumerate_best(sc, state, flight, opts=opts, allowed=region)
    off = serv >= 0
    choices = [np.array([-1]) if not off[i] else (np.flatnonzero(region[i]) - 1) % n
               for i in range(m)]  # fmt: skip
    shape = tuple(len(c) for c in choices)
    count = math.prod(shape)
    # the CPU pools: each UAV's subset code, a sum over the MTs of their bits
    tasks_at = [np.array([i for i in range(m) if off[i] and k in choices[i]], np.int64)
                for k in range(n)]  # fmt: skip
    cpu, bits = tables.pools(tasks_at)
    # the A2A pools: (Σ √b of the tasks migrated from s)² / W^A, in closed form
    mig_to = np.where(off[None, :] & (np.arange(n)[:, None] != serv[None, :]),
                      np.arange(n)[:, None], -1)  # fmt: skip
    coef_k = allocation_coefficients(sc, state.tile((n,)), np.broadcast_to(serv, (n, m)),
                                     mig_to)  # fmt: skip
    root_b = np.sqrt(np.where(mig_to >= 0, coef_k["b"], 0.0))  # (N, M): towards each k
    groups = [[i for i in range(m) if serv[i] == s and (choices[i] != s).any()]
              for s in range(n)]  # fmt: skip
    grid = _Grid(shape, choices, cpu, bits, tasks_at, groups, root_b, sc.bw_a2a)
    value_min, tied = grid.least(2 * LEAF_MARGIN * (grid.scale + 1.0))
    cand = np.stack([c[idx] for c, idx in zip(choices, np.unravel_index(tied, shape),
                                              strict=True)], axis=1)  # fmt: skip
    p = len(cand)
    migrate = np.where(off[None, :] & (cand != serv[None, :]), cand, -1)
    res = allocate(sc, state.tile((p,)), np.broadcast_to(serv, (p, m)), migrate,
                   flight=tuple(np.broadcast_to(f, (p, n)) for f in flight))  # fmt: skip
    if not (res.metrics.similarity[0] >= sc.delta_th):
        return np.inf, None, count, np.inf
    # every pattern's bound is at least its value less each table's largest gap
    # between value and bound: the least bound without a second pass over the grid
    f_low = float(np.min(res.lower - grid.bound_at(cand)))
    size = float(np.max(np.abs(res.cost) + np.abs(res.lower)))
    least_bound = value_min - grid.table_gap
    low = min(float(np.min(res.lower)),
              f_low + least_bound - LEAF_MARGIN * (grid.scale + size))  # fmt: skip
    best, best_dec = np.inf, None
    ok = meets(sc, res.metrics)
    if ok.any():
        j = int(np.argmin(np.where(ok, res.cost, np.inf)))
        best, best_dec = float(res.cost[j]), res.decision.index(j)
    return best, best_dec, count, checked_bound(low, "leaf bound")


#: Patterns evaluated at once by :class:`_Grid` (a block of rows of its two halves).
GRID_BLOCK = 1 << 16


class _Grid:
    """The values of a serving-fixed leaf's patterns (the CPU tables and the A2A
    pools), evaluated without the whole grid in memory: the MTs split into two
    halves, each half's patterns listed once with their per-UAV subset codes and
    per-serving A2A roots, and the grid (first half × second half, C order, so a
    flat index is ``np.ravel_multi_index`` of the choices) taken in blocks of rows.
    """

    def __init__(self, shape, choices, cpu, bits, tasks_at, groups, root_b, w_a2a):
        m = len(shape)
        self.shape, self.choices, self.cpu, self.bits = shape, choices, cpu, bits
        self.tasks_at, self.groups, self.root_b, self.w = tasks_at, groups, root_b, w_a2a
        cut, prod = 0, 1  # the first half: the MTs whose choices multiply to ~√count
        while cut < m and prod * shape[cut] <= math.isqrt(math.prod(shape)) + 1:
            prod *= shape[cut]
            cut += 1
        self.halves = [self._half(range(cut)), self._half(range(cut, m))]
        self.scale = sum(float(np.max(np.abs(tv)) + np.max(np.abs(tb))) for tv, tb in cpu)
        self.table_gap = sum(float(np.max(tv - tb)) for tv, tb in cpu)
        (_, ra), (_, rb) = self.halves
        for s in range(len(groups)):
            if groups[s]:  # the roots are ≥ 0: the largest A2A term from the halves'
                self.scale += 2 * float((ra[s].max() + rb[s].max()) ** 2 / w_a2a)

    def _half(self, mts: range) -> tuple[list, list]:
        """Per UAV: the subset code ``(P,)`` int64 of each of the half's P patterns;
        per serving UAV: its A2A root sum ``(P,)``."""
        mts = list(mts)
        shp = [self.shape[i] for i in mts] or [1]

        def along(j: int, vec: np.ndarray) -> np.ndarray:
            return vec.reshape([shp[j] if q == j else 1 for q in range(len(shp))])

        zero_i, zero_f = np.zeros(shp, np.int64), np.zeros(shp)
        codes = []
        for k, tasks in enumerate(self.tasks_at):
            code = zero_i
            for j, i in enumerate(mts):
                if i in tasks:
                    code = code + along(
                        j, (self.choices[i] == k).astype(np.int64) << self.bits[k][i]
                    )
            codes.append(code.reshape(-1))
        roots = []
        for group in self.groups:
            r = zero_f
            for j, i in enumerate(mts):
                if i in group:
                    r = r + along(j, self.root_b[self.choices[i], i])
            roots.append(r.reshape(-1))
        return codes, roots

    def _block(self, rows: slice) -> np.ndarray:
        """The values ``(R, P_2)`` of the first half's patterns ``rows`` against every
        pattern of the second half."""
        (ca, ra), (cb, rb) = self.halves
        value = 0.0
        for k, (tv, _tb) in enumerate(self.cpu):
            value = value + tv[ca[k][rows, None] + cb[k][None, :]]
        for s, group in enumerate(self.groups):
            if group:
                value = value + (ra[s][rows, None] + rb[s][None, :]) ** 2 / self.w
        return np.broadcast_to(value, (len(ca[0][rows]), len(cb[0])))

    def least(self, tol: float) -> tuple[float, np.ndarray]:
        """The least value over the patterns and the flat indices of those within
        ``tol`` of it."""
        (ca, _), (cb, _) = self.halves
        n_a, n_b = len(ca[0]), len(cb[0])
        step = max(1, GRID_BLOCK // n_b)
        best, near = np.inf, []
        for start in range(0, n_a, step):
            v = self._block(slice(start, start + step))
            low = float(v.min())
            if low > best + tol:
                continue
            best = min(best, low)
            r, c = np.nonzero(v <= low + tol)
            near.append(((start + r) * n_b + c, v[r, c]))
        flat = np.concatenate([f for f, _ in near])
        vals = np.concatenate([x for _, x in near])
        return best, flat[vals <= best + tol]

    def bound_at(self, cand: np.ndarray) -> np.ndarray:
        """The bound of the patterns ``cand (P, M)`` (each MT's executor): the CPU
        tables' bounds and the A2A pools."""
        bound = np.zeros(len(cand))
        for k, (_tv, tb) in enumerate(self.cpu):
            code = np.zeros(len(cand), np.int64)
            for i in self.tasks_at[k]:
                code += (cand[:, i] == k).astype(np.int64) << self.bits[k][i]
            bound += tb[code]
        for group in self.groups:
            if group:
                total = sum(self.root_b[cand[:, i], i] for i in group)
                bound += total**2 / self.w
        return bound
