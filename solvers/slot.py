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
listing every execution choice (:func:`solvers.leaf.leaf_best`, at most
``leaf_patterns`` of them: the execution changes only the A2A and CPU pools, each
tabulated once over its tasks' subsets, so a choice costs a few table reads and
only the least is completed by :func:`solvers.allocate`; its bound is the least
weak-duality bound of the choices), and
the rest (MT i served otherwise, the MTs before it as in the serving; one child per
MT). The relaxation is tight on the serving and loose on the executions, so this
closes most slots at M = 10 in a few relaxations (docs/history.md), where branching on
single options (``branching="option"``, the previous rule, kept as an option) solves
tens to hundreds.
"""

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

import uavopt
from uavopt import Decision, Flight, Scenario, State

from .allocation import checked_bound, compute_budget
from .enumeration import enumerate_best, enumerate_slot, pattern_count
from .relaxation import RELAXATION_LEVELS, solve_relaxation
from .result import Status, relative_gap
from .rounding import complete_pattern, round_relaxed
from .search import Search, SlotProblem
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
    "relative_gap",
    "slot_options",
    "solve_slot",
]

METHODS = ("exact", "relaxed", "greedy")
#: The branching rules of ``solve_slot(method="exact")`` (module docstring).
BRANCHINGS = ("serving", "option")
#: A serving-fixed node lists its execution choices when it has at most this many
#: (by its pools, :mod:`solvers.leaf`: 3^10 = 59 049 of them in about 10 ms at
#: M = 10, 3^14 in about 0.3 s at M = 14, some 100 bytes each); larger ones are
#: branched on their options.
LEAF_PATTERNS = 5_000_000
#: What :func:`solve_slot` returns where δ_th is out of reach (see there).
UNREACHABLE = ("cheapest", "most_similar")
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
        nodes: relaxations solved (the serving-fixed leaves listed by the search are
            not counted: each lists at most ``leaf_patterns`` execution choices by
            its pools, :mod:`solvers.leaf`).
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

    Raises:
        solvers.allocation.CertificateError: a bound came out NaN, or above the cost
            of a decision it bounds (:func:`relative_gap`): never skipped or clamped.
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
    budget = compute_budget(sc, state, flight)  # the battery binds in every relaxation
    root = all_options(opts)
    fallback = time_limit is None  # the clock covers set-up: no cvxpy build under it
    left = None if time_limit is None else max(1e-3, time_limit - (time.perf_counter() - start))
    rel = solve_relaxation(sc, opts, root, budget, fallback, left)
    status, value, y = rel.status, rel.value, rel.y
    bound = checked_bound(value + const if status != "infeasible" else np.inf, "root relaxation")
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
        st = Status.BOUND if status != "infeasible" else Status.INFEASIBLE
        return SlotSolution(None, np.nan, bound, np.nan, 1, elapsed(), st, shortfall)
    if status == "infeasible":  # δ_th out of reach: the ``unreachable`` decision
        cost, dec = unreachable_decision()
        return SlotSolution(dec, cost, np.inf, np.nan, 1, elapsed(), Status.INFEASIBLE, shortfall)
    count = pattern_count(opts)

    def enumerated(prior: SlotSolution | None) -> SlotSolution:
        best, dec, _count, lb = enumerate_best(sc, state, flight, opts=opts)
        nodes = 1 if prior is None else prior.nodes
        if prior is not None:
            lb = max(lb, prior.bound)  # both certified: the larger holds
            if prior.decision is not None and prior.status != Status.LIMIT and prior.cost < best:
                best, dec = prior.cost, prior.decision
        if dec is None:  # every pattern tried: none meets δ_th within the batteries
            c, d = unreachable_decision()
            return SlotSolution(
                d, c, np.inf, np.nan, nodes, elapsed(), Status.INFEASIBLE, shortfall
            )
        g = relative_gap(best, lb, what="slot bound")
        st = Status.OPTIMAL if g <= gap else Status.FEASIBLE
        return SlotSolution(dec, best, lb, g, nodes, elapsed(), st, shortfall)

    if method == "exact" and count <= enumerate_below:
        return enumerated(None)
    # an open search may end in an enumeration (no node limit, few enough patterns)
    fallback_ok = node_limit is None and enumerate_below > 0 and count <= ENUM_FALLBACK

    def maybe_enumerate(sol: SlotSolution) -> SlotSolution:
        """A search that left the gap open: enumerate where that is cheap enough."""
        if sol.status == Status.OPTIMAL or not fallback_ok:
            return sol
        if time_limit is not None and elapsed() + ENUM_SECONDS * count > time_limit:
            return sol
        return enumerated(sol)

    problem = SlotProblem(sc, state, opts, flight, budget, const, fallback)
    # where an enumeration can follow, the search stops in time to leave it room
    search_nodes = FALLBACK_NODES if fallback_ok else node_limit
    search_time = time_limit
    if fallback_ok and time_limit is not None:
        search_time = max(0.0, time_limit - ENUM_SECONDS * count)
    deadline = None if search_time is None else start + search_time
    search = Search(problem, gap, branching, leaf_patterns, deadline, search_nodes)
    search.consider(y)
    search.nodes = 1
    if method == "exact":  # polish the first incumbent
        search.polish(None if time_limit is None else start + time_limit)
    if method == "greedy":
        if search.best_dec is None:
            cost, dec, _ok = complete_pattern(sc, state, *round_relaxed(sc, opts, y), flight)
            return SlotSolution(dec, cost, bound, np.nan, 1, elapsed(), Status.LIMIT, shortfall)
        best = search.best_cost
        g = relative_gap(best, bound, what="slot bound")
        return SlotSolution(
            search.best_dec, best, bound, g, 1, elapsed(), Status.FEASIBLE, shortfall
        )
    search.run(bound, root, y, rel.reduced)
    lower, nodes = search.lower(), search.nodes
    if search.best_dec is None:  # reachable in the relaxation, yet no pattern met δ_th
        # proven only if every node ended infeasible (no limit, no unexplored node)
        st = Status.INFEASIBLE if not search.heap and search.floor == np.inf else Status.LIMIT
        if st == Status.INFEASIBLE:
            cost, dec = unreachable_decision()
        else:
            cost, dec, _ok = complete_pattern(sc, state, *round_relaxed(sc, opts, y), flight)
        out = SlotSolution(dec, cost, lower, np.nan, nodes, elapsed(), st, shortfall)
        return out if st == Status.INFEASIBLE else maybe_enumerate(out)
    best = search.best_cost
    g = relative_gap(best, lower, what="slot bound")
    # "optimal" only where the certified gap reached the request (an exhausted tree
    # whose certificates stay looser than ``gap`` is reported as feasible)
    st = Status.OPTIMAL if g <= gap else Status.FEASIBLE
    out = SlotSolution(search.best_dec, best, lower, g, nodes, elapsed(), st, shortfall)
    return maybe_enumerate(out)
