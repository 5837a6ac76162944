"""A certified lower bound on Σ_t C(t) of an episode, over every policy.

The MTs' motion and tasks do not depend on the UAVs' decisions
(:func:`solvers.planner.exogenous`, tested), so episode ``seed`` fixes MT m's
position and task in every slot t whatever is decided. Only the UAV positions q(t),
the flights and the slot decisions are the policy's. The bound relaxes the horizon
problem slot by slot:

1. **Reachable sets.** From q_n(0), slot t's UAV position lies within horizontal
   distance v_max t dt of q_n(0) (every move is at most v_max dt; clipping to the
   area is a projection onto a convex set that holds q_n(0), so it never lengthens a
   move), inside the area, at an altitude in [z_min, z_max].
2. **Per slot, the positions become decisions of the slot.** Σ_t C(t) ≥ Σ_t min
   over positions in the reachable sets and over the slot's decisions of C(t),
   because the episode's own q(t) is one such choice. Batteries, separation and the
   coupling of consecutive positions are dropped (dropping constraints only lowers
   a minimum).
3. **Flight energy.** Each UAV spends at least dt · P_min per slot, P_min a
   certified lower bound of min_{0 ≤ v ≤ v_max} P(v) (:func:`min_propulsion_power`:
   the blade and parasite terms of P increase with v and the induced one
   decreases, so on [a, b] P ≥ blade(a) + induced(b) + parasite(a)).
4. **Boxes of positions, optimistic channels.** For a box B_n of UAV n's horizontal
   positions, every (MT, UAV) link gets the channel most favourable over the box:
   the gain is 1 / (FS(d) · (P_LoS η_LoS + (1 − P_LoS) η_NLoS)), FS growing with
   the distance d and P_LoS with the elevation θ (κ0, κ1 > 0, checked), so over the
   box it is at most its value at the shortest distance (altitude z_min) with the
   more favourable end of P_LoS over θ ∈ [atan(z_min/ρ_far), atan(z_max/ρ_near)];
   the interference is bounded below by the MTs that every point of the box covers,
   at the least gain (longest distance, altitude z_max, the other end of P_LoS);
   coverage and UAV-UAV links are granted where some point of the boxes allows them,
   the A2A gain at the boxes' shortest distance, no A2A interference. The slot's cost falls as any
   SINR rises (rates, hence latencies and uplink energy, and δ = ABG(SINR), which
   increases with the SINR for g2, g4 > 0, checked) and as options are added, so
   the slot problem under these channels is a relaxation for every position in the
   boxes; its perspective relaxation (:func:`solvers.relaxation.conic_relaxation`)
   gives a certified bound.
5. **Spatial branch and bound.** Per slot, best-first over products of boxes,
   starting from each reachable disk's bounding square clipped to the area: the
   node of least bound is split at the middle of its longest side. Incumbents come
   from :func:`solvers.solve_slot` (greedy) at the box centres pulled into the
   reachable disks, at altitude z_min. Stopped at any node budget, the least bound
   of the open nodes (the pruned ones are at least the incumbent) is a valid slot
   bound, so ``nodes`` trades time for tightness only.

Two objectives: ``"cost"`` bounds Σ_t C(t) of any decisions (δ_th dropped: a policy
may miss it), ``"return"`` bounds -Σ_t r(t) ≥ Σ_t min(B_t(δ_th), B_t(0) + ϑ4): a slot
either meets δ_th or pays the semantic penalty, and the other penalties are ≥ 0, so
the return of every policy is at most minus this bound.

**For which episodes it holds.** "Every policy" means every sequence of decisions that
meets, in every slot, the constraints the relaxation keeps (:data:`BOUND_CONSTRAINTS`:
coverage, J ≤ I, links, positive shares within the bandwidth and CPU budgets, speed
and angles in range). An episode that breaks one of them (shares ×4, say) is outside
the relaxation and may cost less than the bound: it gets no gap
(:func:`episode_gap`, :func:`bound_note`). The constraints the bound drops (δ_th, the
batteries, the separation d_min, the area, which the simulator enforces by clipping)
do not matter: it holds whether or not they are met. docs/bounds.md has the table.
"""

import heapq
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

import uavopt
from uavopt import Scenario, State
from uavopt import cost as C
from uavopt.channel import Channel, a2g_gain, free_space_loss, los_probability, noise_power

from .allocation import checked_bound
from .relaxation import CONIC_LEVELS, conic_relaxation
from .result import Status, relative_gap
from .slot import all_options, flight_energy_term, slot_options, solve_slot

__all__ = [
    "BOUND_CONSTRAINTS",
    "HorizonBound",
    "bound_note",
    "episode_gap",
    "horizon_lower_bound",
    "min_propulsion_power",
    "optimality_gap",
    "slot_lower_bound",
]

OBJECTIVES = ("cost", "return")

#: The constraints (names of :data:`uavopt.VIOLATION_NAMES`) that the horizon bound
#: keeps: the slot problem's of SPEC §6 and the flight ranges of §2 that make the
#: reachable sets. An episode that breaks none of them is bounded; the others
#: (boundary, collision, battery, semantic) the bound drops or the simulator enforces.
BOUND_CONSTRAINTS = (
    "offload_coverage",
    "migrate_local",
    "migrate_link",
    "bw_positive",
    "bw_mig_positive",
    "cpu_positive",
    "bw_budget",
    "bw_mig_budget",
    "cpu_budget",
    "speed",
    "heading",
    "pitch",
)


def optimality_gap(cost: float, bound: float) -> float:
    """The relative gap (Σ C - LB) / |Σ C| of an episode of cost ``cost`` against a
    lower bound ``bound`` (:func:`horizon_lower_bound`): :func:`solvers.result.
    relative_gap` unchecked, signed and never clamped. A bound above the cost gives a
    negative gap, which means the bound does not hold for that episode (use
    :func:`episode_gap`, which prints no gap where it does not).

    Raises:
        CertificateError: ``bound`` is NaN.
    """
    return relative_gap(cost, bound, check=False, what="horizon bound")


def bound_note(row: Mapping[str, Any]) -> str:
    """Why the horizon bound does not hold for the episode of summary ``row``, or
    ``""`` where it does.

    ``row`` is an episode row (:func:`uavopt.rollout.summarize`,
    :func:`solvers.episodes.episode_summary`) with the counts ``v_<name>`` of each
    broken constraint; where they are missing (a row written without them) its total
    ``violations`` decides: any violation, no gap. Returns e.g.
    ``"constraints broken: 12 violations (bw_budget 8, cpu_budget 4)"``.
    """
    keys = [f"v_{k}" for k in BOUND_CONSTRAINTS]
    if not all(k in row for k in keys):
        if "violations" not in row:
            return "constraints not recorded"
        total = int(row["violations"])
        return f"constraints broken: {total} violations" if total else ""
    broken = {k: int(row[f"v_{k}"]) for k in BOUND_CONSTRAINTS if int(row[f"v_{k}"])}
    if not broken:
        return ""
    listed = ", ".join(f"{k} {v}" for k, v in broken.items())
    return f"constraints broken: {sum(broken.values())} violations ({listed})"


def episode_gap(cost: float, bound: float, row: Mapping[str, Any]) -> tuple[float, str]:
    """``(gap, note)`` of an episode against its seed's horizon bound: the
    :func:`optimality_gap` and ``""`` where the bound holds for the episode; NaN and
    :func:`bound_note`'s reason where its decisions broke a constraint the bound keeps
    (no gap is printed for it). What ``uavopt compare``, ``uavopt gap``, ``uavopt
    reproduce`` and notebook 03 report.

    Raises:
        CertificateError: ``bound`` is NaN, or above the cost of an episode it holds
            for by more than rounding (:data:`solvers.result.CERTIFICATE_RTOL`).
    """
    note = bound_note(row)
    if note:
        checked_bound(float(bound), "horizon bound")
        return math.nan, note
    return relative_gap(cost, bound, what="horizon bound"), ""


def min_propulsion_power(sc: Scenario, pieces: int = 4096) -> float:
    """A certified lower bound [W] of min over 0 ≤ v ≤ v_max of P(v): on each of
    ``pieces`` equal intervals [a, b], P ≥ blade(a) + induced(b) + parasite(a)."""
    edges = np.linspace(0.0, sc.v_max, pieces + 1)
    a, b = edges[:-1], edges[1:]
    # blade + parasite at a (both increase with v), induced at b (it decreases): the
    # terms apart by zeroing the others' coefficients in the model's own P(v)
    rising = C.propulsion_power(replace(sc, p1=0.0), a)
    induced = C.propulsion_power(replace(sc, p0=0.0, d0=0.0), b)
    low = rising + induced
    return float(np.min(low) * (1.0 - 1e-12))


def _box_distance(lo: np.ndarray, hi: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shortest and longest horizontal distances ``(N, M)`` from points ``xy (M, 2)``
    to the boxes [lo_n, hi_n] ``(N, 2)``."""
    p = xy[None, :, :]
    near = np.maximum(np.maximum(lo[:, None, :] - p, p - hi[:, None, :]), 0.0)
    far = np.maximum(np.abs(p - lo[:, None, :]), np.abs(p - hi[:, None, :]))
    return np.hypot(near[..., 0], near[..., 1]), np.hypot(far[..., 0], far[..., 1])


def _cell_gains(
    sc: Scenario, near: np.ndarray, far: np.ndarray, z_lo: float, z_hi: float
) -> tuple[np.ndarray, ...]:
    """Over cells whose horizontal distances to the MTs lie in [near, far] and whose
    altitudes lie in [z_lo, z_hi] (any shapes that broadcast): the shortest and
    longest 3-D distances, an upper and a lower bound of the A2G gain."""
    d_near = np.hypot(near, z_lo)
    d_far = np.hypot(far, z_hi)
    # P_LoS increases with the elevation, which lies in [atan(z_lo / far),
    # atan(z_hi / near)]; the gain is 1 / (FS(d) · excess(P_LoS)), excess linear in
    # P_LoS, so its extremes over a cell are at the ends of both ranges
    deg = 180.0 / np.pi
    plos = [los_probability(sc, deg * np.arctan2(z, rho)) for z, rho in ((z_lo, far),
            (z_hi, near))]  # fmt: skip
    gain_hi = np.maximum(*(a2g_gain(sc, p, d_near) for p in plos))
    gain_lo = np.minimum(*(a2g_gain(sc, p, d_far) for p in plos))
    return d_near, d_far, gain_hi, gain_lo


def uplink_sinr_bound(
    sc: Scenario, near: np.ndarray, far: np.ndarray, z_lo: float, z_hi: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(cover, sinr)`` ``(..., M)`` over cells with horizontal MT distances
    ``near``, ``far`` ``(..., M)`` and altitudes [z_lo, z_hi]: whether some point of
    the cell covers MT m, and an upper bound of r_{n,m} over the cell's points (SPEC
    §3: the signal at its best, the interference of the MTs that every point of the
    cell covers, each at its least gain)."""
    return _sinr_bound(sc, *_cell_gains(sc, near, far, z_lo, z_hi))


def _sinr_bound(
    sc: Scenario, d_near: np.ndarray, d_far: np.ndarray, gain_hi: np.ndarray, gain_lo: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`uplink_sinr_bound` from the cells' distances and gains
    (:func:`_cell_gains`)."""
    cover = d_near <= sc.r_u2m
    signal = gain_hi * sc.p_mt
    noise = noise_power(sc, "a2g")
    if sc.interference == "orthogonal":
        return cover, signal / noise
    low = np.where(d_far <= sc.r_u2m, gain_lo * sc.p_mt, 0.0)  # covered all over the cell
    interf = low.sum(axis=-1, keepdims=True) - low  # Σ over the others k ≠ m
    return cover, signal / (np.maximum(interf, 0.0) + noise)


def optimistic_channel(sc: Scenario, lo: np.ndarray, hi: np.ndarray, mt_pos: np.ndarray) -> Channel:
    """The channel most favourable to the slot over UAV boxes ``[lo, hi] (N, 2)``
    (module docstring, step 4): ``cover``, ``links``, ``sinr`` and ``sinr_a2a`` are
    upper bounds (granted where possible) of what any positions in the boxes give."""
    n = sc.n_uav
    near, far = _box_distance(lo, hi, mt_pos[:, :2])
    gains = _cell_gains(sc, near, far, sc.z_min, sc.z_max)
    d_near, gain_hi = gains[0], gains[2]
    cover, sinr = _sinr_bound(sc, *gains)
    # boxes' shortest horizontal distance; altitudes may coincide
    gap = np.maximum(
        np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :]), 0
    )
    d_uav = np.hypot(gap[..., 0], gap[..., 1])
    links = (d_uav <= sc.r_u2u) & ~np.eye(n, dtype=bool)
    with np.errstate(divide="ignore"):
        gain_a2a = np.where(np.eye(n, dtype=bool), 0.0, 1.0 / free_space_loss(sc, d_uav))
    sinr_a2a = gain_a2a * sc.p_uav / noise_power(sc, "a2a")
    return Channel(d_near, d_uav, cover, links, None, gain_hi, gain_a2a, sinr, sinr_a2a)


@dataclass(frozen=True)
class _Slot:
    """What one slot's bound needs: the MTs, their tasks, the UAVs' reachable disks."""

    mt_pos: np.ndarray  # (M, 3)
    task_bits: np.ndarray  # (M,)
    centre: np.ndarray  # (N, 2) q_n(0)
    radius: float  # v_max t dt
    t: int


def _state(sc: Scenario, slot: _Slot, uav_xy: np.ndarray) -> State:
    m = sc.n_mt
    pos = np.concatenate([uav_xy, np.full((sc.n_uav, 1), sc.z_min)], axis=1)
    zero = np.zeros(m)
    return State(pos, slot.mt_pos, zero, zero, zero, slot.task_bits,
                 np.full(sc.n_uav, sc.e_batt), np.int64(slot.t))  # fmt: skip


def _box_value(sc: Scenario, slot: _Slot, lo: np.ndarray, hi: np.ndarray, objective: str) -> float:
    """Certified lower bound of the slot's objective (flight excluded) over the boxes."""
    state = _state(sc, slot, 0.5 * (lo + hi))
    ch = optimistic_channel(sc, lo, hi, slot.mt_pos)

    def relaxed(delta_th: float) -> float:
        s = replace(sc, delta_th=delta_th)
        opts = slot_options(s, state, channel=ch)
        res = conic_relaxation(opts, all_options(opts), delta_th, CONIC_LEVELS)
        if res.status == "infeasible":
            return np.inf
        return res.value if res.status is not None else -np.inf

    free = checked_bound(relaxed(0.0), f"slot {slot.t}: box relaxation")
    if objective == "cost":
        return free
    met = checked_bound(relaxed(sc.delta_th), f"slot {slot.t}: box relaxation at δ_th")
    return min(met, free + sc.pen_semantic)


def _incumbent(sc: Scenario, slot: _Slot, lo: np.ndarray, hi: np.ndarray, objective: str) -> float:
    """The objective (flight excluded) of an actual decision at reachable positions in
    the boxes: the centres pulled into the reachable disks, the greedy slot solve."""
    xy = 0.5 * (lo + hi)
    off = xy - slot.centre
    dist = np.hypot(off[:, 0], off[:, 1])
    scale = np.where(dist > slot.radius, slot.radius / np.maximum(dist, 1e-300), 1.0)
    xy = np.clip(slot.centre + off * scale[:, None], 0.0, sc.area_side)
    state = _state(sc, slot, xy)
    fly = flight_energy_term(sc, uavopt.policies.hover(sc, state))
    free = solve_slot(replace(sc, delta_th=0.0), state, method="greedy").cost - fly
    # an incumbent closes boxes (what is pruned is at least it): a NaN would hide them
    checked_bound(free, f"slot {slot.t}: incumbent")
    if objective == "cost":
        return free
    met = solve_slot(sc, state, method="greedy")
    meets = met.status in (Status.FEASIBLE, Status.OPTIMAL)
    value = checked_bound(met.cost - fly if meets else np.inf, f"slot {slot.t}: incumbent")
    return min(value, free + sc.pen_semantic)


def position_bound(sc: Scenario, slot: _Slot, objective: str, nodes: int) -> float:
    """The slot's position bound (:mod:`solvers.position_bound`), flight excluded:
    C(t) with δ_th dropped, or for the return the least of the bound at δ_th and the
    dropped one plus the semantic penalty."""
    from .position_bound import position_slot_bound

    def at(delta_th: float) -> float:
        return position_slot_bound(sc, slot.mt_pos, slot.task_bits, slot.centre, slot.radius,
                                   delta_th, nodes=nodes).bound  # fmt: skip

    free = at(0.0)
    return free if objective == "cost" else min(at(sc.delta_th), free + sc.pen_semantic)


def slot_lower_bound(
    sc: Scenario, slot: _Slot, objective: str = "cost", nodes: int = 20
) -> tuple[float, float, int]:
    """Spatial branch and bound of one slot (module docstring, step 5); returns (a
    certified lower bound, the best incumbent, nodes solved), flight excluded."""
    r = slot.radius
    lo0 = np.clip(slot.centre - r, 0.0, sc.area_side)
    hi0 = np.clip(slot.centre + r, 0.0, sc.area_side)
    best = _incumbent(sc, slot, lo0, hi0, objective)
    heap = [(_box_value(sc, slot, lo0, hi0, objective), 0, lo0, hi0)]
    solved, made = 1, 0
    while heap and solved < nodes:
        value, _, lo, hi = heapq.heappop(heap)
        if value >= best:  # nothing in this box beats the incumbent
            heapq.heappush(heap, (value, -1, lo, hi))
            break
        side = hi - lo  # (N, 2)
        n, k = np.unravel_index(int(np.argmax(side)), side.shape)
        if side[n, k] <= 0.0:  # every box a point: the relaxation is all there is
            heapq.heappush(heap, (value, -1, lo, hi))
            break
        mid = 0.5 * (lo[n, k] + hi[n, k])
        for part in (0, 1):
            clo, chi = lo.copy(), hi.copy()
            if part == 0:
                chi[n, k] = mid
            else:
                clo[n, k] = mid
            v = max(value, _box_value(sc, slot, clo, chi, objective))
            solved += 1
            best = min(best, _incumbent(sc, slot, clo, chi, objective))
            made += 1
            heapq.heappush(heap, (v, made, clo, chi))
    bound = checked_bound(min([best] + [h[0] for h in heap]), f"slot {slot.t}: bound")
    return bound, best, solved


@dataclass(frozen=True)
class HorizonBound:
    """The result of :func:`horizon_lower_bound`.

    Attributes:
        objective: ``"cost"`` (bounds Σ_t C(t) of every policy) or ``"return"``
            (``bound`` bounds -Σ_t r(t): every policy's return is ≤ -bound).
        bound: the certified lower bound over the horizon.
        slot_bounds: ``(T,)`` each slot's bound, the flight term included.
        slot_incumbents: ``(T,)`` each slot's best value found at actual positions
            (a per-slot relaxation's incumbent, not an achievable episode: the
            positions of consecutive slots are not linked).
        flight: ``(T,)`` the flight term ω_E Σ_n dt P_min / E_batt in each slot.
        nodes: relaxations solved per slot; ``time`` [s].
        position_nodes: the position bound's budget per UAV (0: not used).
    """

    objective: str
    bound: float
    slot_bounds: np.ndarray
    slot_incumbents: np.ndarray
    flight: float
    nodes: int
    time: float
    position_nodes: int = 0


def horizon_lower_bound(
    sc: Scenario,
    seed: int,
    horizon: int | None = None,
    objective: str = "cost",
    nodes: int = 1,
    progress: Callable[[int], None] | None = None,
    position_nodes: int = 0,
) -> HorizonBound:
    """Certified lower bound on Σ_t C(t) (or on -return) of episode ``seed`` over
    every policy (the module docstring has the relaxation and its proof).

    Args:
        sc: the scenario.
        seed: the episode's seed (``reset(sc, default_rng(seed))``).
        horizon: slots, default ``sc.horizon``.
        objective: ``"cost"`` or ``"return"``.
        nodes: relaxations per slot (the spatial branch and bound's budget); any
            budget gives a valid bound, more a tighter one. Default 1 (the
            reachable sets themselves): on calibrated-v1, seed 0, T = 20, 10 nodes
            per slot moved the bound by 0.07 % for 9× the time, the per-slot
            relaxation's own gap being what is left.
        progress: called with 1 after every slot.
        position_nodes: with > 0, each slot's bound is also the position bound
            (:func:`solvers.position_bound.position_slot_bound`, this budget of
            boxes per UAV), and the larger of the two is kept: tighter where the
            interference depends on the positions (paper-v1), a few seconds a slot.
            0 (the default): the box relaxation alone.
    """
    from .planner import exogenous

    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if int(nodes) != nodes or nodes < 1:
        raise ValueError(f"nodes must be an integer >= 1, got {nodes!r}")
    if int(position_nodes) != position_nodes or position_nodes < 0:
        raise ValueError(f"position_nodes must be an integer >= 0, got {position_nodes!r}")
    if not (sc.los_a > 0 and sc.los_b > 0):
        raise ValueError(
            "the horizon bound needs P_LoS to increase with the elevation (los_a, los_b > 0), "
            f"got los_a={sc.los_a}, los_b={sc.los_b}"
        )
    if not (sc.abg_g2 >= 0 and sc.abg_g4 > 0):
        raise ValueError(
            "the horizon bound needs δ to increase with the SINR (abg_g2 >= 0, abg_g4 > 0), "
            f"got abg_g2={sc.abg_g2}, abg_g4={sc.abg_g4}"
        )
    start = time.perf_counter()
    horizon = sc.horizon if horizon is None else int(horizon)
    exo = exogenous(sc, seed, horizon)
    centre = np.asarray(exo.state0.uav_pos, float)[:, :2]
    flight = float(sc.w_energy * sc.n_uav * sc.dt * min_propulsion_power(sc) / sc.e_batt)
    bounds, incumbents, spent = [], [], 0
    for t in range(horizon):
        slot = _Slot(exo.mt_pos[t], exo.task_bits[t], centre, sc.v_max * t * sc.dt, t)
        b, inc, k = slot_lower_bound(sc, slot, objective, nodes)
        if position_nodes:
            b = max(b, position_bound(sc, slot, objective, int(position_nodes)))
        bounds.append(b + flight)
        incumbents.append(inc + flight)
        spent = max(spent, k)
        if progress is not None:
            progress(1)
    slot_bounds = checked_bound(np.array(bounds), "horizon bound: slot bounds")
    total = float(np.sum(slot_bounds))
    if np.isfinite(total):  # the sum's rounding (an infinite sum stays as it is)
        total -= 4 * horizon * np.finfo(float).eps * float(np.abs(slot_bounds).sum())
    return HorizonBound(
        objective=objective,
        bound=float(checked_bound(total, "horizon bound")),
        slot_bounds=slot_bounds,
        slot_incumbents=np.array(incumbents),
        flight=flight,
        nodes=int(nodes),
        time=time.perf_counter() - start,
        position_nodes=int(position_nodes),
    )
