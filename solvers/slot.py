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
:func:`solvers.allocate`; ``method="exact"`` is best-first branch and bound with these
bounds and incumbents. It branches on the serving first (``branching="serving"``):
on the MT whose serving (local, or which UAV receives its task: Σ_k y_{m,n,k}) is
most fractional, "served by its top choice" against "not". A node whose relaxation
serves every MT integrally (its tasks' executions may still be split, the load
balance that migration makes) is partitioned into that serving, solved exactly by
listing every execution choice (:func:`solvers.enumeration.enumerate_best`, at most
``leaf_patterns`` of them, each with its exact shares and weak-duality bound), and
the rest (MT i served otherwise, the MTs before it as in the serving; one child per
MT). The relaxation is tight on the serving and loose on the executions, so this
closes most slots at M = 10 in a few relaxations (RESULTS.md §6.1), where branching on
single options (``branching="option"``, the previous rule, kept as an option) solves
tens to hundreds.
"""

import dataclasses
import heapq
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

import uavopt
from uavopt import Decision, Flight, Scenario, State

from .allocation import _compute_budget
from .enumeration import enumerate_best, enumerate_slot, pattern_count
from .relaxation import RELAXATION_LEVELS, solve_relaxation
from .result import Status
from .rounding import complete_pattern, local_search, round_relaxed
from .slot_problem import (
    all_options,
    flight_energy_term,
    max_similarity,
    most_similar_y,
    reach_of,
    slot_options,
)

__all__ = [
    "RELAXATION_LEVELS",
    "SlotSolution",
    "all_options",
    "enumerate_slot",
    "flight_energy_term",
    "max_similarity",
    "pattern_count",
    "slot_options",
    "solve_slot",
]

METHODS = ("exact", "relaxed", "greedy")
#: The branching rules of ``solve_slot(method="exact")`` (module docstring).
BRANCHINGS = ("serving", "option")
#: A serving-fixed node lists its execution choices when it has at most this many
#: (about 80 ms at 2e-5 s a pattern); larger ones are branched on their options.
LEAF_PATTERNS = 4096
#: What :func:`solve_slot` returns where δ_th is out of reach (see there).
UNREACHABLE = ("cheapest", "most_similar")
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
#: The statuses of :class:`SlotSolution` (see there; :class:`solvers.result.Status`).
STATUSES = tuple(s.value for s in Status)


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
        status: a :class:`solvers.result.Status`: ``"optimal"`` (the certified gap reached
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
    status: Status
    shortfall: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", Status(self.status))  # a clear error if unknown


def solve_slot(
    sc: Scenario,
    state: State,
    method: str = "exact",
    gap: float = 1e-6,
    time_limit: float | None = None,
    flight: Flight | None = None,
    node_limit: int | None = None,
    enumerate_below: int = ENUM_PATTERNS,
    unreachable: str = "cheapest",
    branching: str = "serving",
    leaf_patterns: int = LEAF_PATTERNS,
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
        flight: :class:`uavopt.Flight` (speed, heading, pitch) ``(N,)``; default hover. The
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
        branching: ``"serving"`` (default) or ``"option"``, the search's rule (see
            the module docstring); both are exact.
        leaf_patterns: the largest serving-fixed node ``"serving"`` solves by
            listing its execution choices (:data:`LEAF_PATTERNS`).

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
    if branching not in BRANCHINGS:
        raise ValueError(f"branching must be one of {BRANCHINGS}, got {branching!r}")
    if leaf_patterns < 1:
        raise ValueError(f"leaf_patterns must be >= 1, got {leaf_patterns}")
    if node_limit is not None and node_limit < 1:
        raise ValueError(f"node_limit must be >= 1 or None, got {node_limit}")
    start = time.perf_counter()
    flight = uavopt.policies.hover(sc, state) if flight is None else flight
    flight = Flight(*(np.asarray(f, float) for f in flight))
    opts = slot_options(sc, state)
    shortfall = max(0.0, sc.delta_th - reach_of(opts))
    const = flight_energy_term(sc, flight)
    budget = _compute_budget(sc, state, flight)  # the battery binds in every relaxation
    root = all_options(opts)
    fallback = time_limit is None  # the clock covers set-up: no cvxpy build under it
    left = None if time_limit is None else max(1e-3, time_limit - (time.perf_counter() - start))
    rel = solve_relaxation(sc, opts, root, budget, fallback, left)
    status, value, y = rel.status, rel.value, rel.y
    bound = value + const if status != "infeasible" else np.inf
    if status == "failed":  # no relaxation solved: no bound, round the best-δ options
        y = most_similar_y(sc, opts)

    def elapsed() -> float:
        return time.perf_counter() - start

    def unreachable_decision() -> tuple[float, Decision]:
        """The decision returned where δ_th is out of reach (``unreachable``)."""
        if unreachable == "cheapest" and sc.delta_th > 0:
            left = None if time_limit is None else max(1e-3, time_limit - elapsed())
            free = solve_slot(dataclasses.replace(sc, delta_th=0.0), state, method, gap, left,
                              flight, node_limit, enumerate_below, "most_similar",
                              branching, leaf_patterns)  # fmt: skip
            if free.status != "infeasible":  # else a battery breaks whatever is done
                return free.cost, free.decision
        pattern = round_relaxed(sc, opts, most_similar_y(sc, opts))
        cost, dec, _ok = complete_pattern(sc, state, *pattern, flight)
        return cost, dec

    if method == "relaxed":
        st = "bound" if status != "infeasible" else "infeasible"
        return SlotSolution(None, np.nan, bound, np.nan, 1, elapsed(), st, shortfall)
    if status == "infeasible":  # δ_th out of reach: the ``unreachable`` decision
        cost, dec = unreachable_decision()
        return SlotSolution(dec, cost, np.inf, np.nan, 1, elapsed(), "infeasible", shortfall)
    count = pattern_count(opts)

    def enumerated(prior: SlotSolution | None) -> SlotSolution:
        best, dec, _count, lb = enumerate_best(sc, state, flight, opts=opts)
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
        pattern = round_relaxed(sc, opts, y_node)
        key = np.concatenate(pattern).tobytes()
        if key in seen:  # deeper nodes often round to a pattern met before
            return
        seen.add(key)
        cost, dec, ok = complete_pattern(sc, state, *pattern, flight)
        if ok and cost < best_cost:
            best_cost, best_dec = cost, dec

    consider(y)
    nodes = 1
    if best_dec is not None and method == "exact":  # polish the first incumbent
        deadline = None if time_limit is None else start + time_limit
        ls_cost, ls_dec = local_search(sc, state, opts, best_dec.offload, best_dec.migrate,
                                        flight, deadline=deadline)  # fmt: skip
        if ls_cost < best_cost:
            best_cost, best_dec = ls_cost, ls_dec
    if method == "greedy":
        if best_dec is None:
            cost, dec, _ok = complete_pattern(sc, state, *round_relaxed(sc, opts, y), flight)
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
    leaves = 0
    m_mt, n_uav = sc.n_mt, sc.n_uav
    col_serv = np.concatenate([[0], 1 + np.repeat(np.arange(n_uav), n_uav)])  # 0 local

    def solve_node(allowed: np.ndarray, lb: float, dual: Any) -> tuple[float, Any, Any] | None:
        """Solve a node on what the incumbent leaves of ``allowed`` (reduced-cost
        fixing with ``dual``, its parent's); None when it is pruned (infeasible,
        unexplored, or closed by the incumbent), else (bound, options, (y, dual))."""
        nonlocal floor, nodes
        allowed, cut = fixed(allowed, *dual)
        floor = min(floor, cut)
        if allowed is None:
            return None
        left = None if search_time is None else max(1e-3, search_time - elapsed())
        rel_c = solve_relaxation(sc, opts, allowed, budget, fallback, left)
        nodes += 1
        if rel_c.status == "infeasible":
            return None
        if rel_c.status == "failed":  # unexplored: its parent's bound stays in the result
            floor = min(floor, lb)
            return None
        lb = max(lb, rel_c.value + const)
        consider(np.where(allowed, rel_c.y, 0.0))
        if closed(lb):
            floor = min(floor, lb)
            return None
        return lb, allowed, (rel_c.y, (rel_c.value + const, rel_c.reduced))

    def children(allowed: np.ndarray, i: int, o: int) -> tuple[np.ndarray, np.ndarray]:
        """MT ``i`` takes option ``o``; MT ``i`` does not."""
        fix = allowed.copy()
        fix[i] = False
        fix[i, o] = True
        drop = allowed.copy()
        drop[i, o] = False
        return fix, drop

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
        if y_node is None:  # solve the node now
            solved = solve_node(allowed, lb, dual)
            if solved is None:
                continue
            lb, allowed, (y_node, dual) = solved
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
        if branching == "serving":
            w = np.where(allowed, y_node, 0.0)
            serve_w = np.concatenate([w[:, :1], w[:, 1:].reshape(m_mt, n_uav, n_uav).sum(2)], 1)
            s_top, s_arg = serve_w.max(axis=1), serve_w.argmax(axis=1)
            same = col_serv[None, :] == s_arg[:, None]  # (M, 1 + N²): the top serving's
            region = allowed & same
            small = math.prod(int(k) for k in region.sum(axis=1)) <= leaf_patterns
            served = bool((s_top >= 1.0 - INTEGRAL_TOL).all())  # every MT's serving integral
            if served and (small or (region != allowed).any()):
                if small:  # every execution choice of this serving, exactly (a leaf) ...
                    best_l, dec_l, _count, lb_l = enumerate_best(
                        sc, state, flight, opts=opts, allowed=region
                    )
                    leaves += 1
                    if dec_l is not None and best_l < best_cost:
                        best_cost, best_dec = best_l, dec_l
                    floor = min(floor, lb_l)
                else:  # ... or a node of its own, searched on the execution options
                    made += 1
                    heapq.heappush(heap, (lb, made, region, y_node, dual))
                # ... and the rest of the node: MT i served otherwise, the MTs before
                # it as here (a partition)
                prefix = allowed.copy()
                for i in range(m_mt):
                    others = allowed[i] & ~same[i]
                    if others.any():
                        child = prefix.copy()
                        child[i] = others
                        made += 1
                        heapq.heappush(heap, (lb, made, child, None, dual))
                    prefix[i] &= same[i]
                continue
            if not served:  # the most fractional serving: MT i served by its top choice or not
                i = int(np.argmin(np.where(s_top < 1.0 - INTEGRAL_TOL, s_top, np.inf)))
                for keep in (same[i], ~same[i]):
                    child = allowed.copy()
                    child[i] &= keep
                    made += 1
                    heapq.heappush(heap, (lb, made, child, None, dual))
                continue
            # a serving fixed with too many executions to list: on its options below
        i = int(np.argmin(np.where(fractional, top, np.inf)))  # the most fractional MT
        for child in children(allowed, i, int(np.argmax(weight[i]))):
            made += 1
            heapq.heappush(heap, (lb, made, child, None, dual))
    lower = min([best_cost, floor] + [h[0] for h in heap])
    if best_dec is None:  # reachable in the relaxation, yet no pattern met δ_th
        # proven only if every node ended infeasible (no limit, no unexplored node)
        st = "infeasible" if not heap and floor == np.inf else "limit"
        if st == "infeasible":
            cost, dec = unreachable_decision()
        else:
            cost, dec, _ok = complete_pattern(sc, state, *round_relaxed(sc, opts, y), flight)
        out = SlotSolution(dec, cost, lower, np.nan, nodes, elapsed(), st, shortfall)
        return out if st == "infeasible" else maybe_enumerate(out)
    g = max(0.0, (best_cost - lower) / abs(best_cost))
    # "optimal" only where the certified gap reached the request (an exhausted tree
    # whose certificates stay looser than ``gap`` is reported as feasible)
    st = "optimal" if g <= gap else "feasible"
    out = SlotSolution(best_dec, best_cost, lower, g, nodes, elapsed(), st, shortfall)
    return maybe_enumerate(out)
