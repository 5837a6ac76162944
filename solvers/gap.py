"""How far a policy is from optimal: per-slot certified gaps along its own trajectory,
and the episode cost of the horizon references on the same seed.

Along the policy's trajectory, the slot solver gives for every slot the optimum of
offloading, migration and shares *at the policy's positions and flight*
(:func:`solvers.solve_slot`, with a certified lower bound). So

    policy cost − Σ_t bound(t)   ≥   what better offloading/allocation alone would gain,

a certified decomposition that needs no trust in any learner. The trajectory part
is then measured against the planners (:func:`solvers.plan`, :func:`solvers.mpc`) on
the same seed: their episode costs are achievable (integer-feasible) references, not
bounds.

The slot bound is that of the constrained slot problem (δ_th, the batteries and every
constraint of SPEC §6), so it bounds the policy's C(t) only in the slots where the
policy met all of them: only those slots are counted, and the per-slot rows give the
others no gap (``gap`` NaN, ``gap_note`` says why).
"""

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uavopt import Decision, Scenario, State
from uavopt.rollout import run_episode

from .allocation import checked_bound
from .result import Status
from .slot import max_similarity, solve_slot

__all__ = ["SlotGap", "slot_gaps"]


@dataclass
class SlotGap:
    """Per-slot gaps of one episode of a policy.

    Attributes:
        policy_cost: ``(T,)`` C(t) of the policy's decisions.
        best_cost: ``(T,)`` C(t) of the slot solver's decision at the same state and
            flight (what the policy could have had in that slot).
        bound: ``(T,)`` certified lower bound on C(t) at that state and flight over
            the decisions meeting δ_th and the batteries (``inf`` where status is
            ``"infeasible"``: no decision meets them).
        status: the slot solver's status per slot (``"infeasible"``: proven that
            δ_th is out of reach at those positions, its decision then the
            cheapest: the semantic penalty is paid anyway; ``"limit"``: the time
            limit came before any decision met δ_th, the bound still holds;
            :data:`solvers.slot.STATUSES`).
        policy_semantic_ok: ``(T,)`` bool, δ(t) ≥ δ_th under the policy.
        policy_feasible: ``(T,)`` bool, the policy's decision broke no constraint
            of SPEC §2, §6 and §9 (battery, coverage, budgets, …) in that slot.
        policy_similarity: ``(T,)`` δ(t) under the policy.
        reachable_similarity: ``(T,)`` the largest δ(t) any decision reaches at the
            policy's positions (:func:`solvers.slot.max_similarity`): where the
            policy misses δ_th, whether it could have met it there.
        violations: the episode's count of each broken constraint, as
            ``{"v_<name>": count}`` (:data:`uavopt.VIOLATION_NAMES`, the keys of
            :func:`uavopt.rollout.summarize`): which horizon bound applies
            (:func:`solvers.horizon_bound.bound_note`).
    """

    policy_cost: np.ndarray
    best_cost: np.ndarray
    bound: np.ndarray
    status: list[str] = field(default_factory=list)
    policy_semantic_ok: np.ndarray | None = None
    policy_feasible: np.ndarray | None = None
    policy_similarity: np.ndarray | None = None
    reachable_similarity: np.ndarray | None = None
    violations: dict[str, int] | None = None

    def counted(self) -> np.ndarray:
        """``(T,)`` bool: the slots whose decision gap is certified (the policy met
        δ_th and broke no other constraint, and δ_th was reachable)."""
        ok = np.asarray(self.policy_semantic_ok, bool) & np.array(
            [s != Status.INFEASIBLE for s in self.status], bool
        )
        if self.policy_feasible is not None:
            ok &= np.asarray(self.policy_feasible, bool)
        return ok

    def notes(self) -> list[str]:
        """Per slot, why its decision gap is not certified (``""`` where it is)."""
        out = []
        for t in range(len(self.policy_cost)):
            if self.status[t] == Status.INFEASIBLE:
                out.append("δ_th out of reach at these positions: no bound applies")
            elif self.policy_semantic_ok is not None and not self.policy_semantic_ok[t]:
                out.append("policy missed δ_th")
            elif self.policy_feasible is not None and not self.policy_feasible[t]:
                out.append("constraints broken by the policy")
            else:
                out.append("")
        return out

    def summary(self) -> dict[str, Any]:
        """Episode sums over the slots where the policy met δ(t) ≥ δ_th and broke no
        other constraint (elsewhere the bound of the constrained slot problem does
        not apply to its decision): ``policy_cost``,
        ``best_cost``, ``bound``, ``gap`` (policy cost − Σ bound ≥ 0),
        ``relative_gap`` (gap / |policy cost|; both NaN when no slot is counted:
        no certified gap, not a gap of 0); plus ``slots`` (counted),
        ``slots_policy_missed_delta``, ``slots_infeasible`` (δ_th proven out of
        reach; only these are left out as such) and ``slots_limit`` (the solver's
        limit came first: counted, with their certified bounds)."""
        from .horizon_bound import optimality_gap

        ok = self.counted()
        pol, best, lb = (
            float(np.sum(x[ok])) for x in (self.policy_cost, self.best_cost, self.bound)
        )
        lb = float(checked_bound(lb, "decision gap: Σ slot bounds"))
        return {
            "policy_cost": pol,
            "best_cost": best,
            "bound": lb,
            # no slot counted: no gap (nan), not 0
            "gap": pol - lb if ok.any() else float("nan"),
            "relative_gap": optimality_gap(pol, lb) if ok.any() else float("nan"),
            "slots": int(ok.sum()),
            "slots_policy_missed_delta": int((~np.asarray(self.policy_semantic_ok, bool)).sum()),
            "slots_infeasible": int(sum(s == Status.INFEASIBLE for s in self.status)),
            "slots_limit": int(sum(s == Status.LIMIT for s in self.status)),
            "slots_missed_but_reachable": self._missed_reachable(),
        }

    def _missed_reachable(self) -> int:
        """Slots where the policy missed δ_th although a decision at its positions
        would have met it (-1 when the reachable similarity was not recorded)."""
        if self.reachable_similarity is None or self.policy_semantic_ok is None:
            return -1
        missed = ~np.asarray(self.policy_semantic_ok, bool)
        return int((missed & np.array([s != Status.INFEASIBLE for s in self.status])).sum())

    def rows(self) -> list[dict[str, Any]]:
        """One row per slot (the CSV of ``uavopt gap``): ``gap`` = policy C(t) −
        bound where the slot is counted (:meth:`counted`), NaN elsewhere with
        ``gap_note`` saying why."""
        out = []
        notes = self.notes()
        for t in range(len(self.policy_cost)):
            row = {
                "slot": t,
                "policy_cost": float(self.policy_cost[t]),
                "best_cost": float(self.best_cost[t]),
                "bound": float(self.bound[t]),
                "gap": float(self.policy_cost[t] - self.bound[t]) if not notes[t] else np.nan,
                "gap_note": notes[t],
                "status": self.status[t],
            }
            if self.policy_semantic_ok is not None:
                row["policy_delta_ok"] = bool(self.policy_semantic_ok[t])
            if self.policy_similarity is not None:
                row["policy_similarity"] = float(self.policy_similarity[t])
            if self.reachable_similarity is not None:
                row["reachable_similarity"] = float(self.reachable_similarity[t])
            out.append(row)
        return out


def slot_gaps(
    sc: Scenario,
    policy: Callable[[Scenario, State], Decision],
    seed: int,
    horizon: int | None = None,
    time_limit: float | None = None,
    progress: Callable[[int], None] | None = None,
    node_limit: int | None = 200,
) -> SlotGap:
    """Roll ``policy`` out on episode ``seed`` and solve every slot exactly at its state
    and flight (:func:`solvers.solve_slot`, ``method="exact"``).

    ``time_limit`` [s] and ``node_limit`` (relaxations) per slot, either ``None`` for
    none (default: 200 relaxations, no clock); where one is hit the bound stays
    certified and the gap is wider. A time limit makes the numbers depend on the
    machine's speed and load; a node limit alone (``time_limit=None``) does not. The
    episode itself follows the policy's decisions only.
    """
    pol, best, bound, status, ok, feasible, sim, reach = [], [], [], [], [], [], [], []
    counts: dict[str, int] = {}

    def solve_at(_t: int, state: State, dec: Decision, met: Any, _next: State) -> None:
        sol = solve_slot(sc, state, method="exact", time_limit=time_limit, flight=dec.flight,
                         node_limit=node_limit)  # fmt: skip
        pol.append(float(met.cost))
        ok.append(bool(met.similarity >= sc.delta_th))
        sim.append(float(met.similarity))
        reach.append(max_similarity(sc, state))
        feasible.append(not any(int(v) for k, v in met.violations.items() if k != "semantic"))
        for k, v in met.violations.items():
            counts[f"v_{k}"] = counts.get(f"v_{k}", 0) + int(v)
        best.append(sol.cost)
        # δ_th out of reach: no feasible decision, the bound of the constrained problem
        # is +inf (the slot is not counted; its row says so)
        bound.append(float(checked_bound(sol.bound, f"slot {_t}: bound")))
        status.append(sol.status)

    run_episode(sc, policy, seed, horizon, progress=progress, on_slot=solve_at)
    return SlotGap(
        np.array(pol),
        np.array(best),
        np.array(bound),
        status,
        np.array(ok),
        np.array(feasible),
        np.array(sim),
        np.array(reach),
        counts,
    )
