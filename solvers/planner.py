"""Trajectory planning over the horizon (CasADi/IPOPT), completed slot by slot.

Two planners share one nonlinear program (:func:`solvers.window_nlp.window_nlp`) over a window of H
slots: UAV positions q(t), relaxed offloading I(t) ∈ [0, 1] and a semantic slack
s(t) ≥ 0, with the shares in closed form (:func:`solvers.casadi_model.planner_slot_cost`).

- :func:`plan` — the **clairvoyant reference**: it is given the true MT motion and
  every task of the episode in advance (they do not depend on the UAVs' decisions,
  see :func:`exogenous`), plans the horizon, then completes the plan. It is a
  reference, not a causal policy. By default it plans in consecutive segments of
  ``segment`` slots, each solved together with the next ``lookahead`` slots and
  warm-started from the previous window (``segment=None``: one program over the
  whole horizon, which IPOPT converges far more slowly: see
  ``benchmarks/horizon_solvers.py``).
- :func:`mpc` — the **causal** receding-horizon planner: every ``replan_every``
  slots it re-plans a window of ``window`` slots from the current state, with MTs
  predicted at constant velocity and future tasks at their mean size.

Completion (:func:`complete`): each slot the UAVs fly to the planned next position
and :func:`solvers.solve_slot` picks the integer offloading, the migration and the
exact shares at the actual state, so the executed episode is integer-feasible and
every number comes from :func:`uavopt.step`.

The program, for slots t = 0 … H-1 (SPEC §2, §6, §9):

    min  Σ_t [ C_t(q(t), q(t+1), I(t)) + ρ_s s(t) ]
    s.t. ‖q_n(t+1) − q_n(t)‖ ≤ v_max dt,  q in the box,  ‖q_n − q_n'‖ ≥ d_min,
         Σ_n I_{n,m}(t) ≤ 1,  I_{n,m}(t) (d_{n,m}²/R_U2M² − 1) ≤ 0   (coverage),
         δ(t) + s(t) ≥ δ_th,  Σ_t E_n(t) ≤ remaining battery of n.

(In segments, the battery row caps each window's energy by the battery the plan
leaves; it does not reserve energy for later segments. At paper scale a 200-slot
episode uses under 7 % of E_batt.)

IPOPT runs with MUMPS (the sparse solver every CasADi wheel ships; HSL's MA27/57
are not installed here; ``linear_solver="spral"`` also loads), an
adaptive barrier, exact Hessians of the expanded SX graph and every constraint row
scaled to O(1): without that scaling MUMPS' pivoting made each iteration ~15× slower.

A Ctrl-C during an IPOPT solve raises :class:`KeyboardInterrupt` (CasADi would
otherwise end the solve and go on, :func:`solvers.window_nlp.solve_window`), so no
interrupted plan is executed; :attr:`PlanResult.status` says whether a window
stopped at its iteration cap (``limit``) or failed (``failed``).

Migration is not part of the relaxed program (it would add N²M variables per slot
for a term that the completion step optimises exactly anyway); the completion
chooses it.

The drivers stay together (about 480 lines): the clairvoyant plan, MPC and the
guard share the completion and the exogenous draws.
"""

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

import uavopt
from uavopt import Decision, Scenario, State
from uavopt.mobility import clip_to_box, reflect
from uavopt.policies import POLICIES, fly_towards, kmeans_hover
from uavopt.rollout import run_episode, summarize

from .config import PlannerConfig
from .result import Reference, Status
from .slot import solve_slot
from .window_nlp import WindowPlan, ipopt_outcome, solve_window, window_nlp

__all__ = [
    "Exogenous",
    "PlanResult",
    "PlannerConfig",
    "complete",
    "exogenous",
    "mpc",
    "plan",
    "window_nlp",
]


@dataclass(frozen=True)
class Exogenous:
    """What the UAVs do not control in one episode: the reset state and, for each
    slot t, the MTs' positions, velocities and tasks.

    Attributes:
        state0: the reset :class:`uavopt.State` of the episode.
        mt_pos: ``(T, M, 3)`` [m]; ``mt_vel``, ``mt_heading``: ``(T, M)``;
        task_bits: ``(T, M)`` [bit].
    """

    state0: State
    mt_pos: np.ndarray
    mt_vel: np.ndarray
    mt_heading: np.ndarray
    task_bits: np.ndarray


def exogenous(sc: Scenario, seed: int, horizon: int | None = None) -> Exogenous:
    """The MT motion and tasks of episode ``seed`` (for the clairvoyant planner).

    :func:`uavopt.step` draws the MT moves and the next tasks from the episode's
    generator in a fixed order that does not depend on the decisions, so rolling the
    episode forward with any policy gives the same MTs and tasks (tested).
    """
    horizon = sc.horizon if horizon is None else int(horizon)
    seen: list[State] = []  # the state of every slot, before its step
    if horizon:
        run_episode(sc, uavopt.policies.all_local, seed, horizon,
                    on_slot=lambda t, state, d, m, nxt: seen.append(state))  # fmt: skip
    state0 = seen[0] if seen else uavopt.reset(sc, np.random.default_rng(seed))
    m = sc.n_mt

    def stack(key: str, shape: tuple[int, ...]) -> np.ndarray:
        return np.array([getattr(st, key) for st in seen]).reshape(horizon, *shape)

    return Exogenous(state0, stack("mt_pos", (m, 3)), stack("mt_vel", (m,)),
                     stack("mt_heading", (m,)), stack("task_bits", (m,)))  # fmt: skip


def predict_mts(sc: Scenario, state: State, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Causal forecast for MPC: MT positions ``(H, M, 3)`` at constant velocity
    (the current speed and heading, reflected at the walls like the model) and tasks
    ``(H, M)``: the observed ones now, the mean size u_mean after."""
    j = np.arange(window)[:, None]
    step = state.mt_vel * sc.dt
    xy = np.stack(
        [
            state.mt_pos[:, 0] + j * step * np.cos(state.mt_heading),
            state.mt_pos[:, 1] + j * step * np.sin(state.mt_heading),
        ],
        axis=-1,
    )
    xy = reflect(xy, sc.area_side)[0]
    pos = np.concatenate([xy, np.zeros((window, sc.n_mt, 1))], axis=-1)
    bits = np.full((window, sc.n_mt), 0.5 * (sc.task_bits_min + sc.task_bits_max))
    bits[0] = state.task_bits
    return pos, bits


# ----------------------------------------------------------------------------------
# the nonlinear program
# ----------------------------------------------------------------------------------


def _heuristic_guess(
    sc: Scenario,
    q0: np.ndarray,
    mt_pos: np.ndarray,
    task_bits: np.ndarray,
    policy: Callable[[Scenario, State], Decision] = kmeans_hover,
) -> tuple[np.ndarray, np.ndarray]:
    """Warm start: a heuristic's (default k-means hover's) path and offloading on the
    given MTs."""
    h = mt_pos.shape[0]
    qs, ii = [q0], []
    q = q0
    for t in range(h):
        st = State(
            uav_pos=q,
            mt_pos=mt_pos[t],
            mt_vel=np.zeros(sc.n_mt),
            mt_heading=np.zeros(sc.n_mt),
            mt_heading_mean=np.zeros(sc.n_mt),
            task_bits=task_bits[t],
            battery=np.full(sc.n_uav, sc.e_batt),
            t=np.int64(t),
        )
        dec = policy(sc, st)
        onehot = np.zeros((sc.n_uav, sc.n_mt))
        served = dec.offload >= 0
        onehot[dec.offload[served], np.flatnonzero(served)] = 1.0
        ii.append(onehot)
        q = clip_to_box(sc, uavopt.mobility.fly(sc, q, dec.speed, dec.heading, dec.pitch))
        qs.append(q)
    return np.array(qs), np.array(ii)


# ----------------------------------------------------------------------------------
# completion and the two planners
# ----------------------------------------------------------------------------------


@dataclass
class PlanResult(Reference):
    """An executed (completed) plan of one episode.

    Attributes:
        method: ``"planner"`` (clairvoyant) or ``"mpc"`` (causal).
        clairvoyant: whether the planner knew the MT motion and tasks in advance.
        summary: the per-episode columns of :func:`uavopt.rollout.summarize`
            (``cost`` = Σ_t C(t) of the executed, integer-feasible episode).
        relaxed_cost: Σ_t C(t) of the relaxed plan over the executed slots (each
            slot's value in the window that planned it). It is *not* a lower bound:
            the relaxed program leaves migration out, fixes the CPU shares by a rule
            and IPOPT finds a local optimum (check ``solver_status`` for windows
            stopped at ``max_iter``); it says how well the plan's model predicted
            the completed episode.
        slack_used: Σ_t s(t) over the executed slots, the relaxed program's δ
            shortfall (0: δ_th planned in every slot).
        plan_time: wall time in IPOPT [s]; ``complete_time``: in the completion [s].
        solver_status: IPOPT's return status per solve (MPC: of the plan kept at
            each re-plan); :attr:`status` sums them up.
        iterations: IPOPT iterations per solve.
        slots: per-slot rows (slot, cost, reward, similarity, latency, energy,
            completion status).
        uav_path: ``(T+1, N, 3)`` executed UAV positions; ``mt_path`` ``(T+1, M, 3)``.
        planned_path: ``(T+1, N, 3)`` the relaxed plan (clairvoyant planner).
        trajectory: where the executed episode came from: ``"plan"`` (the completed
            plan), ``"<heuristic>+completion"`` (that heuristic's trajectory,
            completed like the plan) or ``"<heuristic>"`` (its own episode); see
            :attr:`PlannerConfig.baselines`.
        candidates: the return of each candidate episode of :func:`plan`.
    """

    method: str
    clairvoyant: bool
    summary: dict[str, float]
    relaxed_cost: float
    slack_used: float
    plan_time: float
    complete_time: float
    solver_status: list[str]
    iterations: list[int]
    slots: list[dict[str, Any]] = field(default_factory=list)
    uav_path: np.ndarray | None = None
    mt_path: np.ndarray | None = None
    planned_path: np.ndarray | None = None
    config: dict[str, Any] = field(default_factory=dict)
    trajectory: str = "plan"
    candidates: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> str:
        """The result without the paths, as JSON (``cost`` is the episode's Σ C(t))."""
        out = {
            "method": self.method,
            "clairvoyant": self.clairvoyant,
            **self.summary,
            "relaxed_cost": self.relaxed_cost,
            "slack_used": self.slack_used,
            "plan_time": self.plan_time,
            "complete_time": self.complete_time,
            "status": str(self.status),
            "solver_status": self.solver_status,
            "iterations": self.iterations,
            "trajectory": self.trajectory,
            "candidates": self.candidates,
            "config": self.config,
        }
        return json.dumps(out)

    # the result protocol of :mod:`solvers.result`: an achieved episode, a reference
    @property
    def status(self) -> Status:
        """How the planning ended, the worst over its IPOPT solves
        (:func:`solvers.window_nlp.ipopt_outcome` of each ``solver_status``):
        ``failed`` where a solve failed, else ``limit`` where one stopped at its
        iteration cap, else ``feasible``. The episode itself is executed and
        evaluated by the model whatever the status (each slot is completed by
        ``solve_slot``); the planner and MPC are local NLP solves and certify
        nothing. An interrupted solve raises instead (no result)."""
        outcomes = {ipopt_outcome(st) for st in self.solver_status}
        for worst in (Status.FAILED, Status.LIMIT):
            if worst in outcomes:
                return worst
        return Status.FEASIBLE

    @property
    def cost(self) -> float:
        """Σ_t C(t) of the executed episode."""
        return float(self.summary["cost"])

    @property
    def time(self) -> float:
        """[s] planning and completion."""
        return self.plan_time + self.complete_time


def _complete_slot(
    sc: Scenario, state: State, target: np.ndarray, config: PlannerConfig
) -> tuple[Decision, str, float]:
    """The decision of one slot: fly to ``target (N, 3)``, solve the slot; returns the
    decision, the slot solver's status and its δ shortfall (0: δ_th reachable)."""
    flight = fly_towards(sc, state.uav_pos, clip_to_box(sc, target))
    sol = solve_slot(
        sc,
        state,
        method=config.completion,
        time_limit=config.completion_time_limit,
        flight=flight,
        node_limit=config.completion_node_limit,
    )
    return sol.decision, sol.status, sol.shortfall


def complete(
    sc: Scenario,
    seed: int,
    targets: Callable[[int, State], np.ndarray] | None,
    horizon: int,
    config: PlannerConfig,
    progress: Callable[[int], None] | None = None,
    policy: tuple[str, Callable[[Scenario, State], Decision]] | None = None,
) -> tuple[list[uavopt.SlotMetrics], list[dict[str, Any]], np.ndarray, np.ndarray, float]:
    """Execute an episode: each slot the UAVs fly to ``targets(t, state)`` and
    :func:`solvers.solve_slot` sets offloading, migration and shares at the actual
    state; the episode is stepped by :func:`uavopt.step` from ``reset(default_rng(seed))``.
    ``policy`` = (name, heuristic) instead runs the heuristic's own decisions
    (``targets`` unused; each slot's status is the name).

    Returns the slot metrics, per-slot rows, the UAV and MT paths and the time [s]
    spent in the slot solver.
    """
    metrics: list[uavopt.SlotMetrics] = []
    done: list[tuple[Any, float]] = []  # each slot's (status, shortfall)
    spent = 0.0

    def decide(_sc: Scenario, state: State) -> Decision:
        nonlocal spent
        start = time.perf_counter()
        if policy is None:
            dec, status, shortfall = _complete_slot(sc, state, targets(len(done), state), config)
        else:
            dec, status, shortfall = policy[1](sc, state), policy[0], np.nan
        spent += time.perf_counter() - start
        done.append((status, shortfall))
        return dec

    ep = run_episode(sc, decide, seed, horizon, record=True, progress=progress,
                     on_slot=lambda _t, _s, _d, met, _n: metrics.append(met))  # fmt: skip
    rows = [
        {
            **row,
            "violations": int(sum(int(v) for v in met.violations.values())),
            "status": status,
            "shortfall": float(shortfall),
        }
        for row, met, (status, shortfall) in zip(ep.slots, metrics, done, strict=True)
    ]
    return metrics, rows, ep.uav_path, ep.mt_path, spent


def complete_path(
    sc: Scenario,
    seed: int,
    path: np.ndarray,
    horizon: int,
    config: PlannerConfig,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[uavopt.SlotMetrics], list[dict[str, Any]], np.ndarray, np.ndarray, float]:
    """:func:`complete` along a given UAV ``path (T+1, N, 3)``: each slot flies to the
    next position on it (a heuristic's trajectory completed like the plan)."""
    return complete(sc, seed, lambda t, _s: path[t + 1], horizon, config, progress)


def plan(
    sc: Scenario,
    seed: int,
    horizon: int | None = None,
    config: PlannerConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> PlanResult:
    """The clairvoyant planner: plan episode ``seed`` knowing its MTs and tasks, then
    complete it slot by slot (:func:`complete`).

    This planner sees the future (MT motion, every task), yet its trajectory comes
    from local NLP solves (IPOPT): its Σ C(t) is an achieved cost, a reference, not
    a bound on what trajectory planning can reach (and not a policy that could run
    online). Guarded by ``config.baselines`` (see there): the result is the best by
    return of the completed plan and the best heuristic's episode, as run and
    completed like the plan (``trajectory`` and ``candidates`` say which won).
    """
    config = PlannerConfig() if config is None else config
    horizon = sc.horizon if horizon is None else int(horizon)
    exo = exogenous(sc, seed, horizon)
    guide, guide_ep, best_name = kmeans_hover, None, ""
    if config.baselines:  # the best heuristic on this episode warm-starts the plan
        runs = {
            name: complete(sc, seed, None, horizon, config, policy=(name, POLICIES[name]))
            for name in config.baselines
        }
        best_name = max(runs, key=lambda k: summarize(sc, runs[k][0])["return"])
        guide, guide_ep = POLICIES[best_name], runs[best_name]
    seg = horizon if config.segment is None else min(config.segment, horizon)
    length = seg if config.segment is None else min(seg + config.lookahead, horizon)
    q = exo.state0.uav_pos
    battery = np.array(exo.state0.battery, float)
    path, relaxed, slack, status, iters, spent_plan = [q], 0.0, 0.0, [], [], 0.0
    prev: WindowPlan | None = None
    for start in range(0, horizon, seg):
        idx = np.minimum(start + np.arange(length), horizon - 1)  # pad past the end
        weights = (start + np.arange(length) < horizon).astype(float)
        mt_pos, bits = exo.mt_pos[idx], exo.task_bits[idx]
        if prev is None:
            guess_q, guess_i = _heuristic_guess(sc, q, mt_pos, bits, guide)
        else:  # the previous window's look-ahead, then the guiding heuristic from its end
            tail_q, tail_i = prev.positions[seg:], prev.serve[seg:]
            more_q, more_i = _heuristic_guess(
                sc, tail_q[-1], mt_pos[len(tail_i) :], bits[len(tail_i) :], guide
            )
            guess_q = np.concatenate([tail_q, more_q[1:]])
            guess_i = np.concatenate([tail_i, more_i])
        wp = solve_window(sc, config, q, battery, mt_pos, bits, weights, guess_q, guess_i)
        prev = wp
        keep = min(seg, horizon - start)
        path.extend(wp.positions[1 : keep + 1])
        relaxed += float(wp.slot_costs[:keep].sum())
        slack += float(np.maximum(wp.slack[:keep], 0.0).sum())
        battery = battery - wp.uav_energy[:keep].sum(axis=0)
        status.append(wp.status)
        iters.append(wp.iterations)
        spent_plan += wp.time
        q = wp.positions[keep]
    planned = np.array(path)
    metrics, rows, uav, mt, spent = complete(
        sc, seed, lambda t, _s: planned[t + 1], horizon, config, progress
    )
    result = PlanResult(
        method="planner",
        clairvoyant=True,
        summary=summarize(sc, metrics),
        relaxed_cost=relaxed,
        slack_used=slack,
        plan_time=spent_plan,
        complete_time=spent,
        solver_status=status,
        iterations=iters,
        slots=rows,
        uav_path=uav,
        mt_path=mt,
        planned_path=planned,
        config=asdict(config),
    )
    if guide_ep is None:
        result.candidates = {"plan": result.summary["return"]}
        return result
    return _guarded(sc, seed, horizon, config, result, best_name, guide_ep)


def _guarded(
    sc: Scenario,
    seed: int,
    horizon: int,
    config: PlannerConfig,
    result: PlanResult,
    name: str,
    episode: Any,
) -> PlanResult:
    """The best by return of the completed plan, the heuristic ``name``'s own
    ``episode`` (what :func:`complete` returns) and that heuristic's trajectory
    completed like the plan."""
    ran = complete_path(sc, seed, episode[2], horizon, config)
    result.complete_time += ran[4]
    options = {f"{name}+completion": ran, name: episode}
    summaries = {key: summarize(sc, run[0]) for key, run in options.items()}
    result.candidates = {"plan": result.summary["return"]}
    result.candidates.update({key: summ["return"] for key, summ in summaries.items()})
    winner = max(result.candidates, key=lambda k: result.candidates[k])  # ties: the plan
    result.trajectory = winner
    if winner != "plan":
        _metrics, result.slots, result.uav_path, result.mt_path, _spent = options[winner]
        result.summary = summaries[winner]
    return result


def _window_score(wp: WindowPlan, config: PlannerConfig) -> float:
    """What an MPC re-plan minimises: the window's relaxed objective plus the slack
    penalty (a failed solve, non-finite, loses to any finite one)."""
    score = wp.objective + config.slack_weight * float(np.maximum(wp.slack, 0.0).sum())
    return score if np.isfinite(score) else np.inf


def mpc(
    sc: Scenario,
    seed: int,
    horizon: int | None = None,
    config: PlannerConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> PlanResult:
    """The causal receding-horizon planner (MPC) on episode ``seed``.

    Every ``config.replan_every`` slots it solves the window NLP over
    ``config.window`` slots from the current state, with MTs predicted at constant
    velocity and future tasks at their mean size (:func:`predict_mts`); it never
    reads the future. Each re-plan is solved from the starts of
    ``config.mpc_starts`` (the previous window's solution shifted, k-means' path on
    the predicted MTs) and keeps the plan of the lower relaxed objective plus slack
    penalty (a choice made on the prediction alone, so still causal).
    """
    config = PlannerConfig() if config is None else config
    horizon = sc.horizon if horizon is None else int(horizon)
    h = config.window
    cache: dict[str, Any] = {"plan": None, "since": 0}
    log: dict[str, Any] = {"status": [], "iters": [], "time": 0.0, "relaxed": 0.0, "slack": 0.0}

    def targets(t: int, state: State) -> np.ndarray:
        wp = cache["plan"]
        k = t - cache["since"]
        if wp is None or k >= config.replan_every:
            mt_pos, bits = predict_mts(sc, state, h)
            weights = (t + np.arange(h) < horizon).astype(float)
            starts = []
            if wp is not None and "shift" in config.mpc_starts:
                idx = np.minimum(np.arange(h + 1) + k, h)  # shift by k slots, repeat the end
                starts.append((wp.positions[idx], wp.serve[np.minimum(np.arange(h) + k, h - 1)]))
            if wp is None or "heuristic" in config.mpc_starts:
                starts.append(_heuristic_guess(sc, state.uav_pos, mt_pos, bits))
            plans = [
                solve_window(sc, config, state.uav_pos, state.battery, mt_pos, bits, weights, *g)
                for g in starts
            ]
            wp = min(plans, key=lambda p: _window_score(p, config))  # ties: the first
            cache["plan"], cache["since"], k = wp, t, 0
            log["status"].append(wp.status)
            log["iters"].append(sum(p.iterations for p in plans))
            log["time"] += sum(p.time for p in plans)
        log["slack"] += max(0.0, float(wp.slack[k]))  # the slot executed now
        log["relaxed"] += float(wp.slot_costs[k])
        return wp.positions[k + 1]

    metrics, rows, uav, mt, spent = complete(sc, seed, targets, horizon, config, progress)
    return PlanResult(
        method="mpc",
        clairvoyant=False,
        summary=summarize(sc, metrics),
        relaxed_cost=log["relaxed"],
        slack_used=log["slack"],
        plan_time=log["time"],
        complete_time=spent,
        solver_status=log["status"],
        iterations=log["iters"],
        slots=rows,
        uav_path=uav,
        mt_path=mt,
        config=asdict(config),
    )
