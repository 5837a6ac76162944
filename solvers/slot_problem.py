"""The data of one slot's offloading/migration problem (docs/model.md §10).

:func:`slot_options` turns a state into the options of every MT (local, or served
by a covering UAV n and executed at k) and the cost coefficients of each term, from
the model's own functions; the rest are what the solvers read off them: every
option (:func:`all_options`), the flight's constant term, the largest similarity
each MT can reach (:func:`best_similarity`) and whether δ_th is reachable at all.
"""

from dataclasses import dataclass
from typing import Any

import numpy as np

import uavopt
from uavopt import Flight, Scenario, State
from uavopt import cost as C
from uavopt.channel import channel_state

__all__ = [
    "SlotOptions",
    "all_options",
    "best_similarity",
    "flight_energy_term",
    "max_similarity",
    "most_similar_y",
    "reach_of",
    "slot_options",
    "task_terms",
    "uplink_terms",
]


@dataclass(frozen=True)
class SlotOptions:
    """The options and cost coefficients of one slot (module docstring of
    :mod:`solvers.slot` for the cost they make), for M MTs and N UAVs.

    Attributes:
        allowed: ``(M, N, N)`` bool, MT m may be served by n and executed at k
            (k = n: no migration; k a neighbour of n: migrated).
        a: ``(M, N)`` uplink coefficient: the latency term a / x of a task served
            by n with the fraction x of n's bandwidth.
        b: ``(M, N, N)`` A2A coefficient (0 on the diagonal).
        c: ``(M,)`` CPU latency coefficient (c / φ at a fraction φ of a CPU).
        e: ``(M,)`` CPU energy coefficient (e φ² at a fraction φ of a CPU).
        lin_loc: ``(M,)`` the cost of computing locally.
        lin_off: ``(M, N)`` the offloading's linear part (encoding, - ω_S δ / M).
        delta: ``(M, N)`` similarity δ of MT m's task over UAV n's link.
        w_energy: ω_E / E_batt [1/J] (``e`` / w_energy is a task's computing energy
            at a whole CPU [J]).
    """

    allowed: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    e: np.ndarray
    lin_loc: np.ndarray
    lin_off: np.ndarray
    delta: np.ndarray
    w_energy: float = 0.0


def slot_options(sc: Scenario, state: State, channel: Any = None) -> SlotOptions:
    """Allowed options and cost coefficients of one slot, from the model's terms.

    ``channel``: the :class:`uavopt.channel.Channel` to use instead of the one at the
    state's positions (its ``cover``, ``links``, ``sinr`` and ``sinr_a2a`` are read;
    :mod:`solvers.horizon_bound` passes optimistic ones). Shares are fractions of
    each pool.
    """
    if state.batch_shape != ():
        raise ValueError(f"solve_slot takes one slot (batch shape ()), got {state.batch_shape}")
    ch = channel_state(sc, state.uav_pos, state.mt_pos) if channel is None else channel
    n, m = sc.n_uav, sc.n_mt
    u = np.asarray(state.task_bits, float)
    w_lat, w_en, w_sim = C.cost_weights(sc)
    cover = ch.cover.T  # (M, N)
    links = ch.links | np.eye(n, dtype=bool)  # k = n: no migration
    allowed = cover[:, :, None] & links[None, :, :]
    a, delta = uplink_terms(sc, u, ch.sinr.T)
    sinr_a2a = np.where(np.eye(n, dtype=bool), 1.0, ch.sinr_a2a)  # diagonal unused
    b = w_lat * C.migration_latency(sc, u[:, None, None], 1.0, sinr_a2a[None]) / sc.bw_a2a
    b = np.where(np.eye(n, dtype=bool)[None], 0.0, b)
    c, e, lin_loc, lin_enc = task_terms(sc, u)
    lin_off = lin_enc[:, None] - w_sim * delta / m
    return SlotOptions(allowed=allowed, a=a, b=b, c=c, e=e, lin_loc=lin_loc, lin_off=lin_off,
                       delta=delta, w_energy=float(w_en))  # fmt: skip


def uplink_terms(sc: Scenario, task_bits: np.ndarray, sinr: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(a, δ)`` of tasks ``task_bits (M,)`` [bit] over uplinks of SINR ``sinr (M,
    ...)`` (linear): the latency coefficient a (the term a / x at a fraction x of the
    serving UAV's bandwidth) and the similarity δ (:class:`SlotOptions`)."""
    u = np.asarray(task_bits, float).reshape(-1, *([1] * (np.ndim(sinr) - 1)))
    w_lat = C.cost_weights(sc)[0]
    a = w_lat * C.uplink_latency(sc, u * np.ones_like(sinr), 1.0, sinr) / sc.bw_uav
    return a, uavopt.abg_similarity(sc, sinr)


def task_terms(sc: Scenario, task_bits: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(c, e, lin_loc, lin_enc)`` ``(M,)`` of :class:`SlotOptions`: the CPU latency
    and energy coefficients, the cost of computing locally and of the encoding."""
    u = np.asarray(task_bits, float)
    w_lat, w_en, _ = C.cost_weights(sc)
    c = w_lat * C.compute_latency(sc, u, 1.0) / sc.f_uav
    e = w_en * C.compute_energy(sc, u, 1.0) * sc.f_uav**2
    lin_loc = w_lat * C.local_latency(sc, u) + w_en * C.local_energy(sc, u)
    lin_enc = w_lat * C.encode_latency(sc, u) + w_en * C.encode_energy(sc, u)
    return c, e, lin_loc, lin_enc


def all_options(opts: SlotOptions) -> np.ndarray:
    """``(M, 1 + N²)`` bool: local, then every (serving s, executing k) allowed."""
    m = opts.allowed.shape[0]
    return np.concatenate([np.ones((m, 1), bool), opts.allowed.reshape(m, -1)], axis=1)


def flight_energy_term(sc: Scenario, flight: Flight) -> float:
    """ω_E Σ_n E_fly_n / E_batt: the part of C(t) the flight decision fixes."""
    return float(sc.w_energy * np.sum(sc.dt * C.propulsion_power(sc, flight[0])) / sc.e_batt)


def best_similarity(opts: SlotOptions) -> tuple[np.ndarray, np.ndarray]:
    """Per MT, the covering UAV of largest δ and that δ (0 where nobody covers)."""
    delta = np.where(opts.allowed.any(axis=2), opts.delta, -np.inf)  # (M, N)
    top = delta.max(axis=1)
    return delta.argmax(axis=1), np.where(np.isfinite(top), top, 0.0)


def reach_of(opts: SlotOptions) -> float:
    """The largest δ(t) of the slot's options: every MT on its best covering link
    (local gives δ = 0)."""
    return float(np.maximum(best_similarity(opts)[1], 0.0).mean())


def max_similarity(sc: Scenario, state: State) -> float:
    """The largest δ(t) any decision reaches at the state's positions: every MT on
    its best covering link (local: δ = 0). δ_th is reachable iff it is at least δ_th."""
    return reach_of(slot_options(sc, state))


def most_similar_y(sc: Scenario, opts: SlotOptions) -> np.ndarray:
    """Relaxed-option weights that send every MT to its best-similarity UAV."""
    m, n = sc.n_mt, sc.n_uav
    y = np.zeros((m, 1 + n * n))
    best, _delta = best_similarity(opts)
    y[np.arange(m), 1 + best * n + best] = 1.0
    y[~opts.allowed.any(axis=(1, 2)), 0] = 2.0  # covered by nobody: local
    return y
