"""The best-first branch and bound of ``solve_slot(method="exact")`` on one slot.

:class:`Search` holds the incumbent and the tree: it completes rounded relaxations
(:meth:`Search.consider`), polishes the first incumbent by local search, prunes with
certified reduced costs (:meth:`Search.fixed`) and branches on the serving first
(the rules are in :mod:`solvers.slot`'s docstring), listing every execution choice
of a serving-fixed node as a leaf (:func:`solvers.leaf.leaf_best`).
:func:`solvers.solve_slot` formulates the slot, solves the root and reads the result
(:meth:`Search.lower`, the incumbent).
"""

import heapq
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from uavopt import Decision, Flight, Scenario, State

from .allocation import checked_bound
from .leaf import FULL_TABLE_MTS, LEAF_TABLE_CELLS, LeafTables, leaf_best
from .relaxation import solve_relaxation
from .rounding import complete_pattern, local_search, round_relaxed
from .slot_problem import SlotOptions

__all__ = ["INTEGRAL_TOL", "Search", "SlotProblem"]

#: A relaxed option above 1 - this counts as chosen (integral).
INTEGRAL_TOL = 1e-6


def _integral(allowed: np.ndarray, y: np.ndarray) -> bool:
    """Whether every MT's largest allowed relaxed option is 1 (within INTEGRAL_TOL)."""
    return not (np.where(allowed, y, -np.inf).max(axis=1) < 1.0 - INTEGRAL_TOL).any()


@dataclass(frozen=True)
class SlotProblem:
    """One slot as the search reads it.

    Attributes:
        sc, state: the scenario and the slot's state.
        opts: the slot's :class:`~solvers.slot_problem.SlotOptions`.
        flight: the slot's flight (its energy is ``const``).
        budget: ``(N,)`` [J] the batteries left for computing (relaxation rows).
        const: the flight's term of C(t).
        fallback: whether a relaxation without a certificate may fall back to cvxpy.
    """

    sc: Scenario
    state: State
    opts: SlotOptions
    flight: Flight
    budget: np.ndarray
    const: float
    fallback: bool


class Search:
    """Best-first branch and bound over the options of one slot.

    Args:
        p: the :class:`SlotProblem`.
        gap: the relative gap at which a node closes.
        branching: ``"serving"`` or ``"option"`` (:mod:`solvers.slot`).
        leaf_patterns: the largest serving-fixed node listed as a leaf.
        deadline: ``time.perf_counter()`` value at which the search stops, or None.
        node_limit: relaxations (the root counts) after which it stops, or None.

    After :meth:`run`: ``best_cost``/``best_dec`` (the incumbent, inf/None if none met
    δ_th and the batteries), ``nodes`` (relaxations), ``leaves`` (serving-fixed nodes
    listed), ``floor`` (the least bound of every closed or cut region) and ``heap``
    (the open nodes a limit left).
    """

    def __init__(
        self,
        p: SlotProblem,
        gap: float,
        branching: str,
        leaf_patterns: int,
        deadline: float | None,
        node_limit: int | None,
    ) -> None:
        self.p, self.gap, self.branching, self.leaf_patterns = p, gap, branching, leaf_patterns
        self.deadline, self.node_limit = deadline, node_limit
        self.best_cost, self.best_dec = np.inf, None
        self.seen: set[bytes] = set()  # rounded patterns already completed
        self.nodes = 0
        self.leaves = 0
        self.made = 0  # heap entries made (the tie-break)
        self.floor = np.inf
        self.heap: list[tuple[float, int, np.ndarray, Any, Any]] = []
        n = p.sc.n_uav
        self.tables = LeafTables(p.sc, p.state, p.flight)  # shared by the leaves
        self.col_serv = np.concatenate([[0], 1 + np.repeat(np.arange(n), n)])  # 0: local

    # -- incumbents --------------------------------------------------------------------

    def consider(self, y_node: np.ndarray) -> None:
        """Round a relaxed ``y (M, 1 + N²)``, complete it exactly, keep it if better."""
        p = self.p
        pattern = round_relaxed(p.sc, p.opts, y_node)
        key = np.concatenate(pattern).tobytes()
        if key in self.seen:  # deeper nodes often round to a pattern met before
            return
        self.seen.add(key)
        cost, dec, ok = complete_pattern(p.sc, p.state, *pattern, p.flight)
        if ok and cost < self.best_cost:
            self.best_cost, self.best_dec = cost, dec

    def polish(self, deadline: float | None) -> None:
        """Local search from the incumbent (single-MT moves, completed exactly)."""
        p, dec = self.p, self.best_dec
        if dec is None:
            return
        ls_cost, ls_dec = local_search(p.sc, p.state, p.opts, dec.offload, dec.migrate,
                                        p.flight, deadline=deadline)  # fmt: skip
        if ls_cost < self.best_cost:
            self.best_cost, self.best_dec = ls_cost, ls_dec

    def offer(self, cost: float, dec: Decision | None) -> None:
        if dec is not None and cost < self.best_cost:
            self.best_cost, self.best_dec = cost, dec

    # -- pruning -----------------------------------------------------------------------

    def closed(self, lb: float) -> bool:
        return lb >= self.best_cost - self.gap * abs(self.best_cost)

    def fixed(
        self, allowed: np.ndarray, base: float, reduced: Any
    ) -> tuple[np.ndarray | None, float]:
        """Reduced-cost fixing at the incumbent: the options of ``allowed`` whose
        certified reduced costs (at a relaxation of value ``base``, this node's or an
        ancestor's) prove that taking them, or leaving them, cannot beat the
        incumbent are dropped, or made the MT's only option.
        Returns (the options left, None when none is left for some MT; the least
        bound of what was cut off)."""
        if reduced is None or not np.isfinite(self.best_cost):
            return allowed, np.inf
        # the incumbent itself, not less the gap: what is cut off stays at least the
        # final incumbent's cost however much that improves later, so the gap
        # reported never widens through the cut
        threshold = self.best_cost
        # the sums' rounding; an infinite reduced cost (an option no decision of the
        # relaxation can take, or leave) is cut without a margin, not turned into NaN
        finite = np.where(np.isfinite(reduced), np.abs(reduced), 0.0)
        margin = 8 * np.finfo(float).eps * (abs(base) + finite)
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
        if np.array_equal(left, allowed):  # nothing removed: the node itself (no re-push)
            return allowed, cut
        return left, cut

    # -- nodes -------------------------------------------------------------------------

    def _push(self, lb: float, allowed: np.ndarray, y: Any, dual: Any) -> None:
        self.made += 1
        heapq.heappush(self.heap, (lb, self.made, allowed, y, dual))

    def solve_node(
        self, allowed: np.ndarray, lb: float, dual: Any
    ) -> tuple[float, Any, Any] | None:
        """Solve a node on what the incumbent leaves of ``allowed`` (reduced-cost
        fixing with ``dual``, its parent's); None when it is pruned (infeasible,
        unexplored, or closed by the incumbent), else (bound, options, (y, dual))."""
        p = self.p
        allowed, cut = self.fixed(allowed, *dual)
        self.floor = min(self.floor, cut)
        if allowed is None:
            return None
        left = None if self.deadline is None else max(1e-3, self.deadline - time.perf_counter())
        rel = solve_relaxation(p.sc, p.opts, allowed, p.budget, p.fallback, left)
        self.nodes += 1
        if rel.status == "infeasible":
            return None
        if rel.status == "failed":  # unexplored: its parent's bound stays in the result
            self.floor = min(self.floor, lb)
            return None
        # checked: max() would drop a NaN and keep the parent's bound unnoticed
        lb = max(lb, checked_bound(rel.value + p.const, "node relaxation"))
        y = np.where(allowed, rel.y, 0.0)
        # a node the serving branching lists as a leaf needs no rounding: the leaf's
        # optimum is at most its rounded pattern's (the same serving); an integral
        # node is not branched, so its pattern is completed here
        if _integral(allowed, rel.y) or self.leaf_region(allowed, rel.y) is None:
            self.consider(y)
        if self.closed(lb):
            self.floor = min(self.floor, lb)
            return None
        return lb, allowed, (rel.y, (rel.value + p.const, rel.reduced))

    def _leaf(self, region: np.ndarray) -> None:
        """Every execution choice of a serving-fixed ``region``, exactly."""
        p = self.p
        best, dec, _count, lb = leaf_best(p.sc, p.state, p.flight, p.opts, region, self.tables)
        self.leaves += 1
        self.offer(best, dec)
        self.floor = min(self.floor, lb)

    def _serving(self, allowed: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each MT's largest serving weight ``(M,)`` in a relaxed ``y`` and the
        options of that serving ``(M, 1 + N²)``."""
        m, n = self.p.sc.n_mt, self.p.sc.n_uav
        w = np.where(allowed, y, 0.0)
        serve_w = np.concatenate([w[:, :1], w[:, 1:].reshape(m, n, n).sum(2)], 1)
        s_top, s_arg = serve_w.max(axis=1), serve_w.argmax(axis=1)
        return s_top, self.col_serv[None, :] == s_arg[:, None]

    def leaf_region(self, allowed: np.ndarray, y: np.ndarray) -> np.ndarray | None:
        """The serving-fixed region the serving branching lists as a leaf at this
        relaxed ``y`` (every serving integral, few enough execution choices), or None."""
        if self.branching != "serving":
            return None
        s_top, same = self._serving(allowed, y)
        if not (s_top >= 1.0 - INTEGRAL_TOL).all():
            return None
        region = allowed & same
        return region if self.listable(region) else None

    def listable(self, region: np.ndarray) -> bool:
        """Whether a serving-fixed ``region`` is listed as a leaf: at most
        ``leaf_patterns`` execution choices and, where the slot has no whole CPU
        tables (:data:`solvers.leaf.FULL_TABLE_MTS`), per-leaf CPU tables of at most
        :data:`solvers.leaf.LEAF_TABLE_CELLS` entries (2^(tasks that may execute
        there) · M for each UAV)."""
        if math.prod(int(k) for k in region.sum(axis=1)) > self.leaf_patterns:
            return False
        m, n = self.p.sc.n_mt, self.p.sc.n_uav
        if m <= FULL_TABLE_MTS:
            return True
        eligible = region[:, 1:].reshape(m, n, n).any(axis=1).sum(axis=0)
        return sum(2 ** int(e) for e in eligible) * m <= LEAF_TABLE_CELLS

    def branch_serving(self, lb: float, allowed: np.ndarray, y: np.ndarray, dual: Any) -> bool:
        """Branch a node on its serving; False where the serving is fixed and has too
        many execution choices to list (the node is then branched on its options)."""
        m = self.p.sc.n_mt
        s_top, same = self._serving(allowed, y)  # (M, 1 + N²): the top serving's options
        if not (s_top >= 1.0 - INTEGRAL_TOL).all():
            # the most fractional serving: MT i served by its top choice, or not
            i = int(np.argmin(np.where(s_top < 1.0 - INTEGRAL_TOL, s_top, np.inf)))
            for keep in (same[i], ~same[i]):
                child = allowed.copy()
                child[i] &= keep
                self._push(lb, child, None, dual)
            return True
        region = allowed & same
        small = self.listable(region)
        if not small and not (region != allowed).any():
            return False
        if small:  # every execution choice of this serving, exactly (a leaf) ...
            self._leaf(region)
        else:  # ... or a node of its own, searched on the execution options
            self._push(lb, region, y, dual)
        # ... and the rest of the node: MT i served otherwise, the MTs before it as
        # here (a partition)
        prefix = allowed.copy()
        for i in range(m):
            others = allowed[i] & ~same[i]
            if others.any():
                child = prefix.copy()
                child[i] = others
                self._push(lb, child, None, dual)
            prefix[i] &= same[i]
        return True

    def branch_option(self, lb: float, allowed: np.ndarray, weight: np.ndarray, dual: Any) -> None:
        """The most fractional MT takes its largest option, or not."""
        top = weight.max(axis=1)
        i = int(np.argmin(np.where(top < 1.0 - INTEGRAL_TOL, top, np.inf)))
        o = int(np.argmax(weight[i]))
        fix = allowed.copy()
        fix[i] = False
        fix[i, o] = True
        drop = allowed.copy()
        drop[i, o] = False
        for child in (fix, drop):
            self._push(lb, child, None, dual)

    # -- the loop ----------------------------------------------------------------------

    def run(self, bound: float, root: np.ndarray, y: np.ndarray, reduced: Any) -> None:
        """Search from the solved root (its bound, options, relaxed y, reduced costs).

        A node enters the heap with its parent's bound and is solved only when it is
        popped, so nodes that the incumbent closes are never solved. A heap entry:
        (bound, tie-break, options, relaxed y or None, (value, reduced costs) of the
        latest relaxation solved on it or an ancestor, for fixing)."""
        self.heap = [(bound, 0, root, y, (bound, reduced))]
        while self.heap:
            lb, _, allowed, y_node, dual = heapq.heappop(self.heap)
            if self.closed(lb):  # every open node is at least lb: done
                self.floor = min(self.floor, lb)
                self.heap.clear()
                break
            out_of_time = self.deadline is not None and time.perf_counter() > self.deadline
            if out_of_time or (self.node_limit is not None and self.nodes >= self.node_limit):
                heapq.heappush(self.heap, (lb, -1, allowed, y_node, dual))
                break
            if y_node is None:  # solve the node now
                solved = self.solve_node(allowed, lb, dual)
                if solved is None:
                    continue
                lb, allowed, (y_node, dual) = solved
            narrowed, cut = self.fixed(allowed, *dual)
            self.floor = min(self.floor, cut)
            if narrowed is None:
                continue
            if narrowed is not allowed:  # fewer options: its own relaxation bounds it better
                self._push(lb, narrowed, None, dual)
                continue
            if _integral(allowed, y_node):
                # integral: its pattern was completed when the node was solved; its
                # bound stays in the reported one (the completion may be dearer)
                self.floor = min(self.floor, lb)
                continue
            if self.branching == "serving" and self.branch_serving(lb, allowed, y_node, dual):
                continue
            self.branch_option(lb, allowed, np.where(allowed, y_node, -np.inf), dual)

    def lower(self) -> float:
        """The certified lower bound on the slot's optimum the search proved
        (:class:`solvers.allocation.CertificateError` where any part is NaN)."""
        parts = [self.best_cost, self.floor] + [h[0] for h in self.heap]
        return float(np.min(checked_bound(np.array(parts, float), "search bound")))
