"""A slot bound that keeps one position per UAV: prices on the pools and on each MT's
assignment, and a branch and bound over one UAV's position at a time
(docs/bounds.md, "The position bound").

The horizon bound's per-slot relaxation (:mod:`solvers.horizon_bound`, step 4) lets
every (UAV, MT) pair have its most favourable channel over the UAV's whole reachable
box at once. Once the boxes cover the area, each MT is served as if a UAV hovered
right above it, and on paper-v1 (M = 14, interference from every covered MT) that
bound falls far below what any policy reaches. This one keeps the positions:

1. **Pool prices.** For prices λ_W, λ_F ≥ 0 on every UAV's bandwidth and CPU pools,
   weak duality gives, for the decisions of a slot at any UAV positions q,
   C(t) ≥ Σ_m min(ℓ_m, min_n h_m(q_n)) − N (λ_W + λ_F), with
   h_m(q) = e_m + min_x (a_m(q)/x + λ_W x) + min_φ (c_m/φ + e'_m φ² + λ_F φ)
   − ω_δ δ_m(q) / M (0 < x, φ ≤ 1) the priced cost of MT m served and executed by a
   UAV at q, and ℓ_m the cost of computing locally. With one price at every UAV a
   migration never lowers it (its A2A term is ≥ 0 and the CPU price is the same at
   both ends), so no A2A channel is needed. With δ_th kept (the return's bound), a
   price μ ≥ 0 on Σ_m δ_m / M ≥ δ_th adds −μ δ_m / M to h_m and μ δ_th.
2. **Assignment prices.** For any v ∈ R^M, min over q of Σ_m min(ℓ_m, min_n h_m(q_n))
   ≥ Σ_m v_m + Σ_m min(0, ℓ_m − v_m) + Σ_n min over q_n of Σ_m min(0, h_m(q_n) − v_m)
   (each MT's min is at least v_m plus the terms of its chosen option less v_m, and
   only terms below v_m can lower the sum), so the UAVs' positions separate: one
   three-dimensional minimisation per UAV over its reachable set.
3. **Per UAV, a certified minimum.** a_m falls and δ_m rises with the uplink SINR,
   which over a box of positions and an altitude range is bounded by
   :func:`solvers.horizon_bound.uplink_sinr_bound` (the signal at its best, the
   interference of the MTs the whole box covers). So the box's bound of
   Σ_m min(0, h_m − v_m) bounds it at every position in the box; a best-first
   branch and bound over boxes of (x, y, z), starting from the reachable square and
   dropping boxes outside the reachable disk, gives a certified lower bound of the
   minimum at any budget.

The prices are chosen, not proven: a projected subgradient ascent of the bound of
step 2 with the minimum over a finite set of positions (which overestimates it), over
a grid of pool prices. Whatever they are, steps 1-3 make the result a lower bound.
Every share minimum is in closed form (bandwidth) or a bisection with its tangent's
bound (CPU), and the sums' rounding is subtracted.
"""

import heapq
from dataclasses import dataclass

import numpy as np

from uavopt import Scenario
from uavopt import cost as C

from .allocation import checked_bound
from .horizon_bound import _box_distance, uplink_sinr_bound
from .slot_problem import task_terms, uplink_terms

__all__ = ["PositionBound", "bandwidth_value", "cpu_value", "position_slot_bound"]

#: pool prices (per whole pool) the price search tries, for bandwidth and CPU alike
PRICES = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)
#: prices of the similarity threshold tried where δ_th is kept
SIMILARITY_PRICES = (0.0, 0.03, 0.1, 0.3, 1.0)


def bandwidth_value(a: np.ndarray, price: np.ndarray) -> np.ndarray:
    """min over 0 < x ≤ 1 of a / x + price · x: 2 √(a · price) where the minimiser
    √(a / price) ≤ 1, else a + price (any broadcastable shapes, a, price ≥ 0)."""
    a, price = np.broadcast_arrays(np.asarray(a, float), np.asarray(price, float))
    inner = a <= price
    return np.where(inner, 2.0 * np.sqrt(np.where(inner, a, 0.0) * price), a + price)


def cpu_value(c: np.ndarray, e: np.ndarray, price: np.ndarray, steps: int = 60) -> np.ndarray:
    """A lower bound of min over 0 < φ ≤ 1 of f(φ) = c / φ + e φ² + price · φ (c > 0,
    e, price ≥ 0; broadcastable): f is convex, so f(φ*) ≥ f(φ0) + f'(φ0)(φ* − φ0) at
    the bisection's point φ0, whose least value on (0, 1] is at φ = 0 or 1; f(1)
    itself where f' ≤ 0 at 1."""
    c, e, price = np.broadcast_arrays(*(np.asarray(x, float) for x in (c, e, price)))

    def slope(ph: np.ndarray) -> np.ndarray:
        return -c / ph**2 + 2.0 * e * ph + price

    lo, hi = np.zeros_like(c), np.ones_like(c)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        down = slope(mid) < 0
        lo, hi = np.where(down, mid, lo), np.where(down, hi, mid)
    edge = slope(np.ones_like(c)) <= 0  # f falls all the way: its minimum is f(1)
    ph = np.where(edge, 1.0, 0.5 * (lo + hi))
    g = slope(ph)
    # the tangent at φ0 lies below f; its least value on (0, 1] is at 0 (g > 0) or 1
    reach = np.where(g > 0, ph, 1.0 - ph)
    return c / ph + e * ph**2 + price * ph - np.where(edge, 0.0, np.abs(g) * reach)


class _Priced:
    """One slot's priced option costs h_m at a set of pool and similarity prices."""

    def __init__(
        self,
        sc: Scenario,
        mt_pos: np.ndarray,
        task_bits: np.ndarray,
        bw: np.ndarray,
        cpu: np.ndarray,
        sim: np.ndarray,
    ) -> None:
        self.sc, self.mt_pos, self.bits = sc, np.asarray(mt_pos, float), np.asarray(task_bits)
        c, e, self.local, self.enc = task_terms(sc, task_bits)
        self.bw, self.sim = np.asarray(bw, float), np.asarray(sim, float)  # (L,)
        self.cpu = cpu_value(c[None, :], e[None, :], np.asarray(cpu, float)[:, None])  # (L, M)
        self.w_sim = C.cost_weights(sc)[2]

    def h(
        self, near: np.ndarray, far: np.ndarray, z_lo: np.ndarray, z_hi: np.ndarray
    ) -> np.ndarray:
        """``(L, ..., M)`` lower bounds of h_m over positions whose horizontal
        distances to the MTs lie in [near, far] ``(..., M)`` and altitudes in
        [z_lo, z_hi] ``(..., 1)`` (equal ends: h_m at that position); +inf where no
        such position covers MT m."""
        cover, sinr = uplink_sinr_bound(self.sc, near, far, z_lo, z_hi)
        a, delta = uplink_terms(self.sc, self.bits, np.where(cover, sinr, 0.0).T)
        a, delta = a.T, delta.T  # (..., M)
        lead = (slice(None),) + (None,) * a.ndim
        h = (self.enc + bandwidth_value(a[None], self.bw[lead]) + self.cpu[(slice(None),)
             + (None,) * (a.ndim - 1)] - (self.w_sim + self.sim[lead]) * delta[None]
             / self.sc.n_mt)  # fmt: skip
        return np.where(cover[None], h, np.inf)


@dataclass(frozen=True)
class PositionBound:
    """One slot's position bound and how it was reached.

    Attributes:
        bound: the certified lower bound of the slot's objective (flight energy
            excluded).
        estimate: the same bound with each UAV's minimum over the price search's
            finite positions (not a bound: what the prices promised).
        prices: ``(λ_W, λ_F, μ)`` of the certificate.
        nodes: boxes evaluated by the per-UAV branch and bounds, together.
    """

    bound: float
    estimate: float
    prices: tuple[float, float, float]
    nodes: int


def _reachable(centre: np.ndarray, radius: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether boxes [lo, hi] ``(..., 2)`` meet the disk of ``radius`` around
    ``centre (2,)``."""
    gap = np.maximum(np.maximum(lo - centre, centre - hi), 0.0)
    return np.hypot(gap[..., 0], gap[..., 1]) <= radius


def _points(sc: Scenario, mt_pos: np.ndarray, spacing: float, levels: int) -> np.ndarray:
    """``(P, 3)`` the price search's positions: a square grid of ``spacing`` [m] and
    the points right above every MT, each at ``levels`` altitudes."""
    side = np.arange(0.5 * spacing, sc.area_side, spacing)
    xy = np.stack(np.meshgrid(side, side, indexing="ij"), -1).reshape(-1, 2)
    xy = np.concatenate([xy, np.asarray(mt_pos, float)[:, :2]])
    z = np.linspace(sc.z_min, sc.z_max, levels)
    return np.concatenate([np.repeat(xy, len(z), 0), np.tile(z, len(xy))[:, None]], axis=1)


def _at_points(priced: _Priced, pts: np.ndarray) -> np.ndarray:
    """``(L, P, M)`` h_m at the positions ``pts (P, 3)`` (exact channels)."""
    d = np.hypot(*(pts[:, None, :2] - priced.mt_pos[None, :, :2]).transpose(2, 0, 1))
    z = pts[:, 2:3]
    return priced.h(d, d, z, z)


def _dual(v: np.ndarray, local: np.ndarray, mins: np.ndarray, offset: float) -> float:
    """Step 2's value Σ v + Σ min(0, ℓ − v) + Σ_n mins_n + offset."""
    return float(v.sum() + np.minimum(0.0, local - v).sum() + mins.sum() + offset)


def _ascend(
    h: np.ndarray,
    owners: list[np.ndarray],
    local: np.ndarray,
    offset: float,
    iters: int,
    v0: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Assignment prices v ``(M,)`` by subgradient ascent of step 2's value with each
    UAV's minimum over its finite positions (``h (P, M)``, ``owners[n]`` the indices
    of UAV n's reachable positions), from ``v0`` (default each MT's cheapest option);
    returns the best v and its value."""
    if v0 is None:
        v = np.minimum(local, np.min(np.where(np.isfinite(h), h, np.inf), axis=0))
        v = np.where(np.isfinite(v), v, local)
    else:
        v = np.array(v0, float)
    best_v, best = v.copy(), -np.inf
    step = 0.5 * float(np.abs(local).mean() + 1e-12)
    for k in range(iters):
        grad = np.ones_like(v) - (local < v)  # d/dv of Σ v + Σ min(0, ℓ − v)
        mins = np.zeros(len(owners))
        for n, idx in enumerate(owners):
            terms = np.minimum(0.0, h[idx] - v[None])  # (P_n, M)
            tot = terms.sum(1)
            j = int(np.argmin(tot))
            mins[n] = tot[j]
            grad -= terms[j] < 0
        value = _dual(v, local, mins, offset)
        if value > best:
            best, best_v = value, v.copy()
        v = v + step / np.sqrt(k + 1.0) * grad
    return best_v, best


def _uav_minimum(
    priced: _Priced,
    v: np.ndarray,
    centre: np.ndarray,
    radius: float,
    nodes: int,
    tol: float,
    batch: int = 64,
    witnesses: int = 16,
) -> tuple[float, int, np.ndarray]:
    """A certified lower bound of min over one UAV's reachable positions (the disk
    of ``radius`` around ``centre`` in the area, z in [z_min, z_max]) of
    Σ_m min(0, h_m − v_m), at ``priced``'s single price; the boxes evaluated; and
    ``(K, 3)`` positions in the lowest ``witnesses`` open boxes (their corners and
    centres, pulled into the reachable set), where the minimum may lie. Best first,
    ``batch`` boxes split at a time (their children bounded together)."""
    sc = priced.sc
    mt = priced.mt_pos[:, :2]

    def lower(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:  # (K, 3) boxes -> (K,)
        near, far = _box_distance(lo[:, :2], hi[:, :2], mt)  # (K, M)
        h = priced.h(near, far, lo[:, 2:3], hi[:, 2:3])[0]
        return np.minimum(0.0, h - v).sum(-1)

    def inside(p: np.ndarray) -> np.ndarray:  # positions pulled into the disk and area
        off = p[:, :2] - centre
        dist = np.hypot(off[:, 0], off[:, 1])
        pull = np.where(dist > radius, radius / np.maximum(dist, 1e-300), 1.0)
        p[:, :2] = np.clip(centre + off * pull[:, None], 0.0, sc.area_side)
        return p

    def value_at(p: np.ndarray) -> np.ndarray:
        d = np.hypot(*(p[:, None, :2] - mt[None]).transpose(2, 0, 1))
        h = priced.h(d, d, p[:, 2:3], p[:, 2:3])[0]
        return np.minimum(0.0, h - v).sum(-1)

    def corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:  # (8 K, 3)
        pick = np.array(list(np.ndindex(2, 2, 2)), bool)  # (8, 3)
        return np.where(pick[None], hi[:, None], lo[:, None]).reshape(-1, 3)

    def upper(lo: np.ndarray, hi: np.ndarray) -> float:
        """The least value at the boxes' centres and, for boxes under a metre, their
        corners (the coverage edges make the function jump there)."""
        p = [0.5 * (lo + hi)]
        small = (hi - lo).max(axis=1) <= 1.0
        if small.any():
            p.append(corners(lo[small], hi[small]))
        return float(value_at(inside(np.concatenate(p))).min())

    lo0 = np.r_[np.clip(centre - radius, 0.0, sc.area_side), sc.z_min][None]
    hi0 = np.r_[np.clip(centre + radius, 0.0, sc.area_side), sc.z_max][None]
    best = upper(lo0, hi0)
    heap = [(float(lower(lo0, hi0)[0]), 0, lo0[0], hi0[0])]
    solved, made = 1, 0
    while heap and solved < nodes:
        take = []
        while heap and len(take) < batch:
            item = heapq.heappop(heap)
            side = item[3] - item[2]
            if item[0] >= best - tol or side.max() <= 0.0:  # closed, or a point
                heapq.heappush(heap, item)
                break
            take.append(item)
        if not take:
            break
        lo = np.array([it[2] for it in take])
        hi = np.array([it[3] for it in take])
        parent = np.array([it[0] for it in take])
        k = np.argmax(hi - lo, axis=1)
        mid = 0.5 * (lo[np.arange(len(take)), k] + hi[np.arange(len(take)), k])
        clo = np.concatenate([lo, lo])
        chi = np.concatenate([hi, hi])
        rows = np.arange(len(take))
        chi[rows, k] = mid
        clo[len(take) + rows, k] = mid
        keep = _reachable(centre, radius, clo[:, :2], chi[:, :2])
        clo, chi = clo[keep], chi[keep]
        if len(clo) == 0:
            continue
        values = np.maximum(np.concatenate([parent, parent])[keep], lower(clo, chi))
        best = min(best, upper(clo, chi))
        solved += len(clo)
        for val, a, b in zip(values, clo, chi, strict=True):
            made += 1
            heapq.heappush(heap, (float(val), made, a, b))
    low = heapq.nsmallest(witnesses, heap)
    cands = np.empty((0, 3))
    if low:
        lo_w, hi_w = np.array([it[2] for it in low]), np.array([it[3] for it in low])
        cands = np.concatenate([inside(corners(lo_w, hi_w)), inside(0.5 * (lo_w + hi_w))])
    return min([best] + [h[0] for h in heap]), solved, cands


def position_slot_bound(
    sc: Scenario,
    mt_pos: np.ndarray,
    task_bits: np.ndarray,
    centre: np.ndarray,
    radius: float,
    delta_th: float = 0.0,
    nodes: int = 4000,
    spacing: float = 25.0,
    levels: int = 5,
    iters: int = 150,
    rounds: int = 3,
) -> PositionBound:
    """A certified lower bound of a slot's C(t) (flight energy excluded) over every
    decision at every UAV position within horizontal distance ``radius`` of
    ``centre (N, 2)`` in the area and at any altitude (module docstring).

    Args:
        mt_pos, task_bits: the slot's MTs ``(M, 3)`` (on the ground) and tasks ``(M,)``.
        delta_th: 0 for C(t) with the threshold dropped; > 0 for the slots that
            meet δ_th = ``delta_th`` (its price joins the search).
        nodes: each UAV's branch and bound budget of evaluated boxes (any budget
            gives a valid bound; more, a tighter one).
        spacing, levels: the price search's grid [m] and altitudes.
        iters: subgradient steps of the price search per pool price.
        rounds: certifications; after each, the positions where a UAV's minimum may
            lie join the price search's set and the prices are searched again.
    """
    centre = np.asarray(centre, float)
    if np.any(np.asarray(mt_pos, float)[:, 2] != 0.0):
        raise ValueError("the position bound takes MTs on the ground (mt_pos[:, 2] == 0)")
    if not radius >= 0:
        raise ValueError(f"radius must be >= 0, got {radius!r}")
    pts = _points(sc, mt_pos, spacing, levels)
    grid = [(b, f, s) for b in PRICES for f in PRICES
            for s in (SIMILARITY_PRICES if delta_th > 0 else (0.0,))]  # fmt: skip
    bw, cpu, sim = (np.array(x) for x in zip(*grid, strict=True))
    allp = _Priced(sc, mt_pos, task_bits, bw, cpu, sim)
    h_all = _at_points(allp, pts)  # (L, P, M)
    off_all = -sc.n_uav * (bw + cpu) + sim * delta_th
    owners = [np.flatnonzero(np.hypot(*(pts[:, :2] - c).T) <= radius) for c in centre]
    for n, idx in enumerate(owners):
        if idx.size == 0:  # no grid point in a small disk: the disk's centre
            owners[n] = np.array([len(pts) + n])
    extra = np.concatenate([centre, np.full((len(centre), 1), sc.z_min)], 1)
    h_all = np.concatenate([h_all, _at_points(allp, extra)], axis=1)
    # a short ascent at every pool price, then a long one at the best
    scores = [_ascend(h_all[i], owners, allp.local, off_all[i], iters // 5)[1]
              for i in range(len(grid))]  # fmt: skip
    i = int(np.argmax(scores))
    one = _Priced(sc, mt_pos, task_bits, bw[i : i + 1], cpu[i : i + 1], sim[i : i + 1])
    h, off = h_all[i], float(off_all[i])
    v, estimate = _ascend(h, owners, one.local, off, iters)
    tol = 1e-4 * float(np.abs(one.local).sum())
    bound, spent = -np.inf, 0
    # a disk that holds the whole area is every UAV's reachable set: one minimum
    covers_all = radius >= np.sqrt(2.0) * sc.area_side
    for r in range(rounds):
        # certify v; then add the positions where each UAV's minimum may lie and
        # re-ascend from v (a valid bound at every round: the best is kept)
        mins, found = [], []
        seen: dict[tuple[float, ...], tuple[float, np.ndarray]] = {}
        for c in centre:
            key = () if covers_all else (float(c[0]), float(c[1]))
            if key not in seen:
                low, k, cands = _uav_minimum(one, v, c, radius, nodes, tol)
                seen[key] = (low, cands)
                spent += k
            mins.append(seen[key][0])
            found.append(seen[key][1])
        mins_arr = np.array(mins)
        value = _dual(v, one.local, mins_arr, off)
        scale = float(np.abs(v).sum() + np.abs(one.local).sum() + np.abs(mins_arr).sum() + 1.0)
        bound = max(bound, value - 16 * len(v) * np.finfo(float).eps * scale)
        if r == rounds - 1:  # no certification follows: no new prices needed
            break
        new = np.concatenate(found)
        start = h.shape[0]
        h = np.concatenate([h, _at_points(one, new)[0]])
        within = np.hypot(*(new[None, :, :2] - centre[:, None]).transpose(2, 0, 1)) <= radius
        owners = [np.concatenate([own, start + np.flatnonzero(w)]) for own, w in
                  zip(owners, within, strict=True)]  # fmt: skip
        v, estimate = _ascend(h, owners, one.local, off, iters, v0=v)
    bound = checked_bound(bound, "position bound")
    return PositionBound(bound, estimate, (float(bw[i]), float(cpu[i]), float(sim[i])), spent)
