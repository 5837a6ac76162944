"""Episode roll-outs of a policy and their per-episode summary.

The summary columns are shared by every command that runs episodes (``simulate``,
``solve``, ``evaluate``), so that results compare directly.
"""

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .cost import cost_weights
from .scenario import Scenario
from .slot import reset, step
from .types import VIOLATION_NAMES, Decision, SlotMetrics, State

__all__ = [
    "EPISODE_COLUMNS",
    "SUMMARY_COLUMNS",
    "Episode",
    "ci95",
    "cost_terms",
    "run_episode",
    "slot_row",
    "state_after",
    "summarize",
]

#: Per-episode summary columns with their meaning (units in brackets).
EPISODE_COLUMNS: dict[str, str] = {
    "return": "Σ_t r(t) (undiscounted)",
    "cost": "Σ_t C(t)",
    "latency": "mean latency per task over all slots and MTs [s]",
    "energy": "mean total energy E_total per slot [J]",
    "similarity": "mean δ(t) over the slots",
    "sem_ok": "share of slots with δ(t) ≥ δ_th",
    "violations": "total count of every broken constraint over the episode",
    "penalty": "Σ_t penalty(t) (= -return - cost)",
}
#: The columns summarised over seeds and printed (the penalty is -return - cost).
SUMMARY_COLUMNS: tuple[str, ...] = tuple(c for c in EPISODE_COLUMNS if c != "penalty")


@dataclass
class Episode:
    """One episode: its summary and, when recorded, the trajectory.

    Attributes:
        summary: the :data:`EPISODE_COLUMNS` values plus ``v_<name>`` counts.
        uav_path: ``(T+1, N, 3)`` [m] UAV positions (when recorded).
        mt_path: ``(T+1, M, 3)`` [m] MT positions (when recorded).
        slots: per-slot rows (slot, cost, reward, similarity, latency_total [s, summed
            over the MTs], energy_total [J]).
    """

    summary: dict[str, float]
    uav_path: np.ndarray | None = None
    mt_path: np.ndarray | None = None
    slots: list[dict[str, float]] = field(default_factory=list)


def slot_row(t: int, m: SlotMetrics) -> dict[str, float]:
    """One slot of unbatched metrics as a row: slot, cost, reward, similarity,
    latency_total [s, summed over the MTs], energy_total [J]."""
    return {
        "slot": t,
        "cost": float(m.cost),
        "reward": float(m.reward),
        "similarity": float(m.similarity),
        "latency_total": float(m.latency_total),
        "energy_total": float(m.energy_total),
    }


def ci95(x: Any) -> float:
    """Half-width of the 95 % confidence interval of the mean of ``x`` over episodes
    or seeds (Student t); nan for fewer than two values (no interval from one)."""
    from scipy import stats

    x = np.asarray(x, float)
    if len(x) < 2:
        return float("nan")
    return float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))


def cost_terms(
    sc: Scenario, summary: dict[str, float], slots: int | None = None
) -> dict[str, float]:
    """Σ_t C(t) of an episode split by the terms of C(t) (SPEC §9), from its
    :func:`summarize` row: ``latency`` a · M · T · (mean latency per task),
    ``energy`` b · T · (mean E_total per slot), ``similarity`` -c · T · (mean δ), with
    (a, b, c) of :func:`uavopt.cost.cost_weights` and T = ``slots`` (default the
    scenario's horizon). They sum to ``summary["cost"]``; being linear in the
    summary, the terms of a mean of rows are the mean of their terms."""
    a, b, c = cost_weights(sc)
    t = sc.horizon if slots is None else slots
    return {
        "latency": a * sc.n_mt * t * summary["latency"],
        "energy": b * t * summary["energy"],
        "similarity": -c * t * summary["similarity"],
    }


def summarize(sc: Scenario, metrics: list[SlotMetrics]) -> dict[str, float]:
    """Per-episode summary (:data:`EPISODE_COLUMNS`) of unbatched slot metrics."""
    lat = np.array([m.latency for m in metrics])
    sim = np.array([m.similarity for m in metrics])
    out = {
        "latency": float(lat.mean()),
        "energy": float(np.mean([m.energy_total for m in metrics])),
        "similarity": float(sim.mean()),
        "sem_ok": float(np.mean(sim >= sc.delta_th)),
        "cost": float(np.sum([m.cost for m in metrics])),
        "penalty": float(np.sum([m.penalty for m in metrics])),
        "return": float(np.sum([m.reward for m in metrics])),
    }
    counts = {f"v_{k}": int(np.sum([m.violations[k] for m in metrics])) for k in VIOLATION_NAMES}
    out["violations"] = int(sum(counts.values()))
    out.update(counts)
    return out


def run_episode(
    sc: Scenario,
    policy: Callable[[Scenario, State], Decision],
    seed: int,
    horizon: int | None = None,
    record: bool = False,
    progress: Callable[[int], None] | None = None,
    on_slot: Callable[[int, State, Decision, SlotMetrics, State], None] | None = None,
) -> Episode:
    """Roll ``policy`` out for one episode from ``reset(sc, default_rng(seed))``.

    Args:
        sc: the scenario (unbatched episode).
        policy: ``policy(sc, state) -> Decision``; a policy with a ``reset()``
            method (one that keeps memory between slots, e.g.
            :class:`rl.policy.LearnedPolicy`'s last positions) has it called first.
        seed: the episode's seed; the same seed gives the same numbers.
        horizon: number of slots, default ``sc.horizon``.
        record: keep the UAV and MT paths and the per-slot rows.
        progress: called with 1 after every slot (a progress bar's update).
        on_slot: called after every slot with ``(t, state, decision, metrics,
            next_state)``: the slot's state, what the policy decided there, its
            metrics and the state of slot t + 1 (for loops that need more than the
            summary: :func:`state_after`, :func:`solvers.planner.exogenous`,
            :func:`solvers.planner.complete`, :func:`solvers.gap.slot_gaps`).
    """
    rng = np.random.default_rng(seed)
    state = reset(sc, rng)
    if callable(getattr(policy, "reset", None)):  # memory from an earlier episode goes
        policy.reset()
    horizon = sc.horizon if horizon is None else int(horizon)
    metrics: list[SlotMetrics] = []
    uav, mt, slots = [state.uav_pos], [state.mt_pos], []
    for t in range(horizon):
        decision = policy(sc, state)
        before = state
        state, m = step(sc, state, decision, rng)
        if on_slot is not None:
            on_slot(t, before, decision, m, state)
        metrics.append(m)
        if record:
            uav.append(state.uav_pos)
            mt.append(state.mt_pos)
            slots.append(slot_row(t, m))
        if progress is not None:
            progress(1)
    ep = Episode(summarize(sc, metrics), slots=slots)
    if record:
        ep.uav_path, ep.mt_path = np.array(uav), np.array(mt)
    return ep


def state_after(
    sc: Scenario, policy: Callable[[Scenario, State], Decision], seed: int, slots: int
) -> State:
    """The state of slot ``slots`` of the episode ``reset(sc, default_rng(seed))``
    when ``policy`` decides every slot before it (slot 0 is the reset state)."""
    if slots == 0:
        return reset(sc, np.random.default_rng(seed))
    last: list[State] = []
    run_episode(sc, policy, seed, slots, on_slot=lambda t, s, d, m, nxt: last.append(nxt))
    return last[-1]
