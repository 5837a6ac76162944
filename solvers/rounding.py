"""From a relaxed pattern to a decision: rounding, exact completion, local search.

:func:`round_relaxed` takes each MT's largest relaxed option and repairs δ(t) towards
δ_th; :func:`complete_pattern` gives a pattern its exact shares
(:func:`solvers.allocate`); :func:`local_search` improves a pattern by single-MT
moves, each completed exactly. Used by :func:`solvers.solve_slot` for its incumbents.
"""

import time

import numpy as np

import uavopt
from uavopt import Decision, Flight, Scenario, State

from .allocation import allocate
from .slot_problem import SlotOptions, all_options, best_similarity

__all__ = ["complete_pattern", "local_search", "meets", "round_relaxed"]


def meets(sc: Scenario, metrics: uavopt.SlotMetrics) -> np.ndarray:
    """``(...)`` bool: δ(t) ≥ δ_th and no battery runs out."""
    return (metrics.similarity >= sc.delta_th) & (metrics.violations["battery"] == 0)


def round_relaxed(sc: Scenario, opts: SlotOptions, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Each MT takes its largest relaxed option; while δ(t) < δ_th, the MT that gains
    most similarity by moving to its best-δ UAV (without migration) moves."""
    n, m = sc.n_uav, sc.n_mt
    pick = np.argmax(np.where(all_options(opts), y, -np.inf), axis=1)  # 0 local, else 1+sN+k
    serv = np.where(pick > 0, (pick - 1) // n, -1)
    exe = np.where(pick > 0, (pick - 1) % n, -1)
    best, best_delta = best_similarity(opts)
    for _ in range(m):
        got = np.where(serv >= 0, opts.delta[np.arange(m), np.maximum(serv, 0)], 0.0)
        if got.mean() >= sc.delta_th:
            break
        gain = best_delta - got
        if gain.max() <= 0:
            break
        i = int(np.argmax(gain))
        serv[i], exe[i] = best[i], best[i]
    migrate = np.where((serv >= 0) & (exe != serv), exe, -1)
    return serv.astype(np.int64), migrate.astype(np.int64)


def complete_pattern(sc, state, offload, migrate, flight) -> tuple[float, Decision, bool]:
    """Exact shares of a pattern; (C(t), decision, meets δ_th and the battery)."""
    res = allocate(sc, state, offload, migrate, flight=flight)
    return float(res.cost), res.decision, bool(meets(sc, res.metrics))


def local_search(
    sc: Scenario,
    state: State,
    opts: SlotOptions,
    offload: np.ndarray,
    migrate: np.ndarray,
    flight: Flight,
    rounds: int = 20,
    deadline: float | None = None,
    chunk: int | None = None,
) -> tuple[float, Decision | None]:
    """Best-improvement 1-opt search from a pattern: every single-MT change of option
    is completed by batched :func:`allocate` calls (``chunk`` patterns each) per
    round. Returns the best (C(t), decision) meeting δ_th and the battery, or (inf,
    None). Stops at ``deadline`` (``time.perf_counter()`` value) between chunks
    (default size: about 2e5 MT entries a chunk, so that one takes well under 0.1 s)."""
    m, n = sc.n_mt, sc.n_uav
    chunk = max(16, min(2048, 200_000 // m)) if chunk is None else chunk
    moves = [(-1, -1)] + [(s, k) for s in range(n) for k in range(n)]
    best_cost, best_dec = np.inf, None
    cur = (offload.copy(), migrate.copy())
    for _ in range(rounds):
        cand_off, cand_mig = [cur[0]], [cur[1]]
        for i in range(m):
            for s, k in moves:
                if s >= 0 and not opts.allowed[i, s, k]:
                    continue
                mig = -1 if (s < 0 or k == s) else k
                if cur[0][i] == s and cur[1][i] == mig:
                    continue
                o, g = cur[0].copy(), cur[1].copy()
                o[i], g[i] = s, mig
                cand_off.append(o)
                cand_mig.append(g)
        offs, migs = np.array(cand_off), np.array(cand_mig)
        round_cost, round_dec, round_pat = np.inf, None, None
        for lo in range(0, len(offs), chunk):
            if deadline is not None and time.perf_counter() > deadline:
                break
            o, g = offs[lo : lo + chunk], migs[lo : lo + chunk]
            batch = (len(o),)
            fl = tuple(np.broadcast_to(f, (*batch, n)).copy() for f in flight)
            res = allocate(sc, state.tile(batch), o, g, flight=fl)
            ok = meets(sc, res.metrics)
            if not ok.any():
                continue
            j = int(np.argmin(np.where(ok, res.cost, np.inf)))
            if res.cost[j] < round_cost:
                round_cost, round_dec = float(res.cost[j]), res.decision.index(j)
                round_pat = (o[j], g[j])
        if round_dec is None or round_cost >= best_cost:
            break
        best_cost, best_dec, cur = round_cost, round_dec, round_pat
        if deadline is not None and time.perf_counter() > deadline:
            break
    return best_cost, best_dec
