"""Exhaustive search over a slot's offloading/migration patterns (small instances).

Every pattern completed by the exact allocation, with each pattern's weak-duality
bound: :func:`solvers.solve_slot`'s method on slots with few patterns and its
fallback after a search that left the gap open; :func:`enumerate_slot` is the
reference the tests compare the branch and bound with.
"""

import itertools
import math

import numpy as np

import uavopt
from uavopt import Decision, Flight, Scenario, State

from .allocation import allocate, checked_bound
from .rounding import meets
from .slot_problem import SlotOptions, slot_options

__all__ = ["allowed_choices", "enumerate_best", "enumerate_slot", "pattern_count"]


def _pattern_choices(opts: SlotOptions) -> list[list[tuple[int, int]]]:
    """Per MT, its (serving UAV, migration target) options, local (-1, -1) first."""
    per_mt = []
    for m in range(opts.allowed.shape[0]):
        choices = [(-1, -1)]
        for s, k in zip(*np.nonzero(opts.allowed[m]), strict=True):
            choices.append((int(s), -1 if k == s else int(k)))
        per_mt.append(choices)
    return per_mt


def allowed_choices(allowed: np.ndarray) -> list[list[tuple[int, int]]]:
    """Per MT, its (serving UAV, migration target) options among ``allowed (M, 1 +
    N²)`` (column 0 local, then (s, k) at 1 + s N + k)."""
    n = math.isqrt(allowed.shape[1] - 1)
    per_mt = []
    for row in allowed:
        cols = np.flatnonzero(row)
        s, k = (cols - 1) // n, (cols - 1) % n
        per_mt.append([(-1, -1) if c == 0 else (int(a), -1 if a == b else int(b))
                       for c, a, b in zip(cols, s, k, strict=True)])  # fmt: skip
    return per_mt


def pattern_count(opts: SlotOptions) -> int:
    """The number of offloading/migration patterns of a slot (local counts)."""
    m = opts.allowed.shape[0]
    # exact (a Python int): a float product overflows to inf beyond M ~ 500
    return math.prod(1 + int(k) for k in opts.allowed.reshape(m, -1).sum(1))


def enumerate_best(
    sc: Scenario,
    state: State,
    flight: Flight,
    chunk: int = 100_000,
    opts: SlotOptions | None = None,
    allowed: np.ndarray | None = None,
) -> tuple[float, Decision | None, int, float]:
    """Every pattern completed by :func:`allocate` at ``flight``: (best C(t) meeting
    δ_th and the battery, its decision, patterns, certified bound). The bound is the
    least :attr:`Allocation.lower` (weak duality per pattern) over the patterns that
    reach δ_th (an exact test: δ(t) depends on the pattern only); inf when none.
    ``opts``: the slot's :func:`slot_options`, when the caller has them;
    ``allowed``: ``(M, 1 + N²)`` bool (:func:`solvers.slot_problem.all_options`'
    layout), only the patterns it allows (default: every pattern).

    Raises:
        solvers.allocation.CertificateError: a pattern's bound is NaN (never skipped:
            ``min`` would drop it, and with it a whole batch of patterns).
    """

    opts = slot_options(sc, state) if opts is None else opts
    best, best_dec, count, bound = np.inf, None, 0, np.inf
    choices = _pattern_choices(opts) if allowed is None else allowed_choices(allowed)
    patterns = itertools.product(*choices)
    fl = tuple(np.broadcast_to(f, (chunk, sc.n_uav)) for f in flight)
    while block := list(itertools.islice(patterns, chunk)):
        combos = np.array(block)  # (P, M, 2)
        p = len(combos)
        count += p
        tiled = state.tile((p,))
        res = allocate(sc, tiled, combos[..., 0], combos[..., 1], flight=tuple(f[:p] for f in fl))
        reach = res.metrics.similarity >= sc.delta_th
        checked_bound(res.lower, "enumeration: pattern bounds")
        if reach.any():
            bound = min(bound, float(np.min(res.lower[reach])))
        ok = meets(sc, res.metrics)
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
    flight = Flight(*(np.asarray(f, float) for f in uavopt.policies.hover(sc, state)))
    best, dec, count, _bound = enumerate_best(sc, state, flight, chunk)
    return best, dec, count
