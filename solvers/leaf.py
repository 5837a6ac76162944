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
"""

import itertools
import math

import numpy as np

from uavopt import Decision, Flight, Scenario, State

from .allocation import (
    allocate,
    allocation_coefficients,
    allocation_lower_bound,
    checked_bound,
    compute_budget,
    cpu_kkt_battery,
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
    subset of its eligible tasks ``tasks_at[k]`` (bit j: the j-th of them), all
    executors' subsets solved in one batch."""
    n, m = sc.n_uav, sc.n_mt
    sizes = [1 << len(t) for t in tasks_at]
    rows = sum(sizes)
    exe = np.full((rows, m), -1)
    at = 0
    for k, tasks in enumerate(tasks_at):
        codes = np.arange(sizes[k])
        for bit, t in enumerate(tasks):
            exe[at : at + sizes[k], t] = np.where((codes >> bit) & 1 == 1, k, -1)
        at += sizes[k]
    member = exe >= 0
    c, e = (np.broadcast_to(coef[key], (rows, m)) for key in ("c", "e"))
    c_n, e_n = c / sc.f_uav, e * sc.f_uav**2  # per unit share of a UAV's CPU
    e_j = np.broadcast_to(coef["e_j"], (rows, m))
    bud = np.broadcast_to(budget, (rows, n))
    phi, mu, nu = cpu_kkt_battery(c_n, e_n, e_j, exe, n, bud)
    with np.errstate(divide="ignore", invalid="ignore"):
        value = np.where(member, c_n / phi + e_n * phi * phi, 0.0).sum(axis=1)
    none = np.full((rows, m), -1)
    zero = np.zeros((rows, m))
    part = {"a": zero, "b": zero, "serv": none, "src": none, "exe": exe,
            "c": c, "e": e, "e_j": e_j}  # fmt: skip
    bound = checked_bound(allocation_lower_bound(sc, part, phi, mu, nu, bud),
                          "leaf: CPU pool bounds")  # fmt: skip
    edges = np.cumsum([0, *sizes])
    return [(value[a:b], bound[a:b]) for a, b in itertools.pairwise(edges)]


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

    def along(i: int, vec: np.ndarray) -> np.ndarray:
        """MT i's per-choice ``vec`` on axis i of the pattern grid."""
        return vec.reshape([shape[i] if j == i else 1 for j in range(m)])

    # the CPU pools: each UAV's subset code, a sum over the MTs of their bits
    tasks_at = [np.array([i for i in range(m) if off[i] and k in choices[i]], np.int64)
                for k in range(n)]  # fmt: skip
    cpu, bits = tables.pools(tasks_at)
    value = bound = np.zeros([1] * m)
    scale = 0.0  # the largest size of any pattern's terms (the rounding margin's)
    for k, (tv, tb) in enumerate(cpu):
        code = sum((along(i, (choices[i] == k).astype(np.int32) << bits[k][i])
                    for i in tasks_at[k]), np.zeros([1] * m, np.int32))  # fmt: skip
        value, bound = value + tv[code], bound + tb[code]
        scale += float(np.max(np.abs(tv)) + np.max(np.abs(tb)))
    # the A2A pools: (Σ √b of the tasks migrated from s)² / W^A, in closed form
    mig_to = np.where(off[None, :] & (np.arange(n)[:, None] != serv[None, :]),
                      np.arange(n)[:, None], -1)  # fmt: skip
    coef_k = allocation_coefficients(sc, state.tile((n,)), np.broadcast_to(serv, (n, m)),
                                     mig_to)  # fmt: skip
    root_b = np.sqrt(np.where(mig_to >= 0, coef_k["b"], 0.0))  # (N, M): towards each k
    for s in range(n):
        group = [i for i in range(m) if serv[i] == s and (choices[i] != s).any()]
        if group:
            total = sum(along(i, root_b[choices[i], i]) for i in group)
            a2a = total**2 / sc.bw_a2a
            value, bound = value + a2a, bound + a2a
            scale += 2 * float(np.max(a2a))
    value, bound = (np.broadcast_to(x, shape).reshape(-1) for x in (value, bound))
    # the patterns tied with the least (within rounding), completed exactly; the
    # constant F of C(t) and of its bound is read off them (δ(t) is the serving's)
    tied = np.flatnonzero(value <= np.min(value) + 2 * LEAF_MARGIN * (scale + 1.0))
    cand = np.stack([c[idx] for c, idx in zip(choices, np.unravel_index(tied, shape),
                                              strict=True)], axis=1)  # fmt: skip
    p = len(cand)
    migrate = np.where(off[None, :] & (cand != serv[None, :]), cand, -1)
    res = allocate(sc, state.tile((p,)), np.broadcast_to(serv, (p, m)), migrate,
                   flight=tuple(np.broadcast_to(f, (p, n)) for f in flight))  # fmt: skip
    if not (res.metrics.similarity[0] >= sc.delta_th):
        return np.inf, None, count, np.inf
    f_low = float(np.min(res.lower - bound[tied]))
    size = float(np.max(np.abs(res.cost) + np.abs(res.lower)))
    low = min(float(np.min(res.lower)),
              f_low + float(np.min(bound - LEAF_MARGIN * (scale + size))))  # fmt: skip
    best, best_dec = np.inf, None
    ok = meets(sc, res.metrics)
    if ok.any():
        j = int(np.argmin(np.where(ok, res.cost, np.inf)))
        best, best_dec = float(res.cost[j]), res.decision.index(j)
    return best, best_dec, count, checked_bound(low, "leaf bound")
