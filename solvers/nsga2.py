"""NSGA-II baseline of the paper, slot by slot (pymoo).

Each slot is a three-objective problem over one slot's decisions (SPEC §6): minimise
(L_total, E_total, -δ(t)) subject to δ(t) ≥ δ_th and the flight constraints of SPEC §2.
The slot's decision is the member of the final (feasible, rank-0) front with the
lowest weighted cost C(t) (SPEC §9).

Encoding. Every gene is a real in [0, 1]; a population ``X (P, D)`` with
``D = 5 M + 3 N`` decodes, vectorised, into a batched :class:`uavopt.Decision`:

- ``X[:, 0:M]`` offloading: option ``floor(g · K_m)`` of the K_m = 1 + |{n : m ∈ M_n}|
  options {local} ∪ covering UAVs (in UAV order) — coverage holds by construction.
- ``X[:, M:2M]`` migration: option ``floor(g · K)`` of {keep} ∪ N_n, the linked
  neighbours of the serving UAV n — the link constraint holds by construction; a local
  task never migrates.
- ``X[:, 2M:3M]``, ``X[:, 3M:4M]``, ``X[:, 4M:5M]`` uplink, A2A and CPU ratios: each UAV
  splits its pool in proportion to ``share_floor + g`` over the tasks it serves,
  migrates or executes — every share > 0 and every budget is met exactly.
- ``X[:, 5M:5M+N]`` speed ``v_max · g``; ``X[:, 5M+N:5M+2N]`` heading ``-π + 2π g``
  (π itself maps to -π); ``X[:, 5M+2N:]`` pitch: ``a = 2g - 1`` and
  ``sin θV = a · hi`` (a ≥ 0) or ``a · |lo|`` (a < 0), with [lo, hi] the range of
  sin θV that keeps z in [z_min, z_max] at this speed (as in ``uavopt.env.actions``).
  The speed is then scaled down along the same direction until the horizontal move
  stays inside [0, L]²; the box being convex, the altitude still holds. So the
  boundary constraint holds by construction.

Collisions (d_min, SPEC §2) and the battery cannot be guaranteed by the encoding;
they are the pymoo constraint ``G[:, 1]``, with δ(t) ≥ δ_th as ``G[:, 0]``. The
initial population holds hover members (greedy best-SINR offloading and all-local,
equal shares), so that a member meeting the flight constraints exists whenever
hovering does.

Randomness: ``minimize(..., seed=s)`` makes pymoo 0.6.2 build its own
``np.random.default_rng(s)`` (``Algorithm.setup``) and hand it to every operator as
``random_state``; it does not touch numpy's global RNG, and no operator falls back
to an unseeded ``default_rng()`` (pymoo's default where none is handed; both checked
by tests). The random part of the initial population is drawn here from
``default_rng(seed)``; an episode seeds slot t with :func:`slot_seed` (seed, t). No
clock enters: the budget is ``pop_size`` x ``n_gen`` evaluations, so the decisions
do not depend on the machine's load (their last bits depend on the CPU's kernels,
which :mod:`uavopt.kernels` pins).
"""

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.problem import Problem
from pymoo.operators.crossover.sbx import SBX
from pymoo.operators.mutation.pm import PM
from pymoo.optimize import minimize

import uavopt
from uavopt import Decision, Scenario, SlotMetrics, State
from uavopt.channel import channel_state, uav_distances
from uavopt.mobility import pitch_in_range

from .config import NSGA2Config
from .result import Reference, Status
from .slot import max_similarity

__all__ = ["NSGA2Config", "NSGA2Result", "SlotProblem", "nsga2_policy", "nsga2_slot", "slot_seed"]


@dataclass(frozen=True)
class NSGA2Result(Reference):
    """The result of :func:`nsga2_slot` for one slot.

    Attributes:
        decision: the chosen :class:`uavopt.Decision` (unbatched).
        cost: C(t) of ``decision`` by :func:`uavopt.evaluate_slot`.
        feasible: the decision meets δ(t) ≥ δ_th (dropped where out of reach, see
            :attr:`NSGA2Config.unreachable`) and the flight constraints (no
            collision, no boundary violation, no empty battery). When false no
            member met them and ``decision`` is the member of least constraint
            violation.
        reachable: whether δ_th can be met in this slot at all.
        front_size: members of the final front (rank 0 among feasible members, or
            1 when none is feasible).
        time: wall time [s] of the solve.
        evaluations: decisions evaluated.
        metrics: :class:`uavopt.SlotMetrics` of ``decision``.
        front: the final front's decisions, batch shape ``(front_size,)``.
        front_cost: ``(front_size,)`` C(t) of each front member (inf for a member
            that breaks a constraint).
    """

    decision: Decision
    cost: float
    feasible: bool
    front_size: int
    time: float
    evaluations: int
    metrics: SlotMetrics
    front: Decision
    front_cost: np.ndarray
    reachable: bool = True

    # the result protocol of :mod:`solvers.result`
    @property
    def status(self) -> Status:
        """``feasible`` (a member met the constraints; NSGA-II certifies nothing),
        ``infeasible`` (δ_th out of reach: exact test) or ``limit``."""
        if self.feasible:
            return Status.FEASIBLE
        return Status.LIMIT if self.reachable else Status.INFEASIBLE


def _ranked(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each row of ``mask (..., K)``: the indices of its true entries first (in
    order, then the rest) and their count. Returns ``(..., K)`` int and ``(...)`` int."""
    order = np.argsort(~mask, axis=-1, kind="stable")
    return order, mask.sum(axis=-1)


def _pick(gene: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Option ``floor(gene · count)`` of ``count`` options (gene = 1 gives the last)."""
    return np.minimum(np.floor(gene * count).astype(np.int64), count - 1)


class SlotProblem(Problem):
    """One slot as a vectorised pymoo problem (see the module docstring for the genes).

    ``_evaluate(X (P, D))`` decodes the whole population and calls
    :func:`uavopt.evaluate_slot` once on it; it fills ``F (P, 3)`` =
    (L_total [s], E_total [J], -δ(t)) and ``G (P, 2)`` = (δ_th - δ(t),
    flight violation), feasible where ``G ≤ 0``. The flight violation is
    Σ_{ordered pairs} max(0, d_min - d)/d_min at q(t+1) plus the counts of UAVs leaving
    the box and of empty batteries. Each counted breach adds at least 1, more than any
    δ shortfall (at most δ_th ≤ 1), so among infeasible members pymoo's least
    violation prefers one that flies safely.
    """

    def __init__(self, sc: Scenario, state: State, config: NSGA2Config | None = None) -> None:
        if state.batch_shape != ():
            raise ValueError(f"SlotProblem takes one slot (batch shape ()), got "
                             f"{state.batch_shape}")  # fmt: skip
        self.sc, self.state = sc, state
        self.config = NSGA2Config() if config is None else config
        n, m = sc.n_uav, sc.n_mt
        ch = channel_state(sc, state.uav_pos, state.mt_pos)
        # SPEC §3: offload options per MT, migration options per serving UAV
        self.cover_order, self.cover_count = _ranked(np.asarray(ch.cover).T)  # (M, N), (M,)
        links = np.asarray(ch.links) & ~np.eye(n, dtype=bool)
        self.link_order, self.link_count = _ranked(links)  # (N, N), (N,)
        self._tiled: dict[int, State] = {}
        # δ_th out of reach whatever is decided (the flight does not change this
        # slot's channel)
        self.reachable = max_similarity(sc, state) >= sc.delta_th
        self.delta_th = sc.delta_th
        if not self.reachable and self.config.unreachable == "cheapest":
            self.delta_th = 0.0
        super().__init__(n_var=5 * m + 3 * n, n_obj=3, n_ieq_constr=2, xl=0.0, xu=1.0)

    # ---- decoding ---------------------------------------------------------------
    def decode(self, x: np.ndarray) -> Decision:
        """Decisions ``(P, ...)`` of genes ``x (P, D)`` (or one ``(D,)`` -> unbatched)."""
        x = np.asarray(x, float)
        if x.ndim == 1:
            return self.decode(x[None]).index(0)
        sc, n, m = self.sc, self.sc.n_uav, self.sc.n_mt
        g = np.clip(x, 0.0, 1.0)
        parts = np.split(g, np.cumsum([m] * 5 + [n] * 2), axis=1)
        g_off, g_mig, g_bw, g_bwm, g_cpu, g_v, g_h, g_p = parts

        # SPEC §6: I_{n,m} only if m ∈ M_n
        k = _pick(g_off, 1 + self.cover_count)  # (P, M), 0 = local
        cover_uav = self.cover_order[np.arange(m), np.maximum(k - 1, 0)]
        offload = np.where(k > 0, cover_uav, -1)
        off = offload >= 0
        serv = np.maximum(offload, 0)
        # SPEC §6: J_{n,n',m} ≤ I_{n,m}, only if n' ∈ N_n
        j = _pick(g_mig, 1 + self.link_count[serv])
        target = self.link_order[serv, np.maximum(j - 1, 0)]
        migrate = np.where(off & (j > 0), target, -1)
        migrated = migrate >= 0
        exe = np.where(migrated, migrate, offload)

        floor = self.config.share_floor
        uav = np.arange(n)[:, None]

        def share(gene: np.ndarray, owner: np.ndarray, used: np.ndarray, pool: float):
            w = np.where(used, floor + gene, 0.0)  # (P, M)
            mine = (owner[:, None, :] == uav) & used[:, None, :]  # (P, N, M)
            total = (mine * w[:, None, :]).sum(axis=-1)  # (P, N)
            denom = np.take_along_axis(total, np.maximum(owner, 0), axis=-1)
            return np.where(used, pool * w / np.where(used, denom, 1.0), 0.0)

        bw = share(g_bw, offload, off, sc.bw_uav)
        bw_mig = share(g_bwm, offload, migrated, sc.bw_a2a)
        cpu = share(g_cpu, exe, off, sc.f_uav)
        speed, heading, pitch = self._flight(g_v, g_h, g_p)
        return Decision(offload, migrate, bw, bw_mig, cpu, speed, heading, pitch)

    def _flight(self, g_v: np.ndarray, g_h: np.ndarray, g_p: np.ndarray):
        """Speed, heading, pitch ``(P, N)`` whose move stays in the box (SPEC §2)."""
        sc = self.sc
        pos = np.asarray(self.state.uav_pos, float)  # (N, 3)
        x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
        speed = sc.v_max * g_v
        heading = -np.pi + 2.0 * np.pi * g_h
        heading = np.where(heading >= np.pi, -np.pi, heading)  # the range is [-π, π)
        step = speed * sc.dt
        pitch = pitch_in_range(sc, z, speed, 2.0 * g_p - 1.0)
        # shorten the move along its own direction until x, y stay in [0, L]
        horiz = step * np.cos(pitch)
        scale = np.ones_like(step)
        for c, d in ((x, horiz * np.cos(heading)), (y, horiz * np.sin(heading))):
            room = np.where(d > 0, sc.area_side - c, c)  # distance to the wall ahead
            ad = np.abs(d)
            scale = np.minimum(scale, np.where(ad > room, room / np.where(ad > 0, ad, 1.0), 1.0))
        return speed * np.clip(scale, 0.0, 1.0), heading, pitch

    def encode_hover(self, offload: np.ndarray) -> np.ndarray:
        """Genes ``(D,)`` of ``offload (M,)`` (every target must be local or covering)
        without migration, equal shares, hovering UAVs."""
        n, m = self.sc.n_uav, self.sc.n_mt
        k = np.zeros(m)
        for i, t in enumerate(np.asarray(offload)):
            if t >= 0:
                k[i] = 1 + int(np.nonzero(self.cover_order[i] == t)[0][0])
        g_off = (k + 0.5) / (1 + self.cover_count)
        hover = np.concatenate([np.zeros(n), np.full(n, 0.5), np.full(n, 0.5)])
        return np.concatenate([g_off, np.zeros(m), np.full(3 * m, 0.5), hover])

    # ---- pymoo ------------------------------------------------------------------
    def metrics(self, x: np.ndarray) -> tuple[Decision, SlotMetrics]:
        """Decoded decisions and their :func:`uavopt.evaluate_slot` metrics, ``x (P, D)``."""
        x = np.atleast_2d(x)
        p = len(x)
        if p not in self._tiled:
            self._tiled[p] = self.state.tile((p,))
        dec = self.decode(x)
        return dec, uavopt.evaluate_slot(self.sc, self._tiled[p], dec)

    def constraints(self, met: SlotMetrics) -> np.ndarray:
        """``G (P, 2)``: δ_th - δ(t) (SPEC §9; 0 - δ(t) where δ_th is out of reach
        and ``unreachable="cheapest"``) and the flight violation (SPEC §2)."""
        sc = self.sc
        d = uav_distances(met.uav_pos_next)  # (P, N, N) at q(t+1), as the model counts
        off_diag = ~np.eye(sc.n_uav, dtype=bool)
        depth = np.where(off_diag, np.maximum(0.0, sc.d_min - d) / sc.d_min, 0.0).sum(axis=(-1, -2))
        v = met.violations
        flight = depth + v["collision"] + v["boundary"] + v["battery"]
        return np.stack([self.delta_th - met.similarity, flight], axis=-1)

    def _evaluate(self, x, out, *args, **kwargs):
        _dec, met = self.metrics(x)
        out["F"] = np.stack([met.latency_total, met.energy_total, -met.similarity], axis=-1)
        out["G"] = self.constraints(met)


def _initial_population(
    problem: SlotProblem, config: NSGA2Config, rng: np.random.Generator
) -> np.ndarray:
    """``(pop_size, D)``: the hover members (if configured), then uniform genes."""
    x = rng.random((config.pop_size, problem.n_var))
    if config.seed_hover:
        sc, state = problem.sc, problem.state
        greedy = uavopt.policies.best_sinr_offload(sc, state)
        seeds = [problem.encode_hover(greedy), problem.encode_hover(np.full(sc.n_mt, -1))]
        seeds = seeds[: config.pop_size]
        x[: len(seeds)] = seeds
    return x


def nsga2_slot(
    sc: Scenario, state: State, config: NSGA2Config | None = None, seed: int = 0
) -> NSGA2Result:
    """Solve one slot with NSGA-II and return the front member of lowest C(t).

    Args:
        sc: the scenario.
        state: one slot's state (batch shape ``()``, numpy).
        config: the hyper-parameters, default :class:`NSGA2Config`.
        seed: seed of the initial population and of pymoo's own generator; the same
            (state, config, seed) gives the same decision.

    Returns:
        :class:`NSGA2Result`. The decision always passes :func:`uavopt.check_decision`
        and never leaves the box; when no member meets δ_th and the flight
        constraints, ``feasible`` is false and the least-violating member is returned.
    """
    config = NSGA2Config() if config is None else config
    start = time.perf_counter()
    problem = SlotProblem(sc, state, config)
    rng = np.random.default_rng(seed)
    algorithm = NSGA2(
        pop_size=config.pop_size,
        sampling=_initial_population(problem, config, rng),
        crossover=SBX(prob=config.sbx_prob, eta=config.sbx_eta),
        mutation=PM(eta=config.pm_eta),
        eliminate_duplicates=config.eliminate_duplicates,
        return_least_infeasible=True,
    )
    # pymoo derives np.random.default_rng(seed) from this (no global seeding)
    res = minimize(problem, algorithm, ("n_gen", config.n_gen), seed=int(seed), verbose=False)
    front = np.atleast_2d(res.opt.get("X"))
    g = np.atleast_2d(res.opt.get("G"))
    feasible = bool(np.all(g <= 0.0, axis=-1).any())
    dec, met = problem.metrics(front)
    cost = np.where(np.all(g <= 0.0, axis=-1), met.cost, np.inf)
    if feasible:
        best = int(np.argmin(cost))
    else:  # pymoo keeps the single least-violating member
        best = int(np.argmin(np.maximum(g, 0.0).sum(axis=-1)))
    return NSGA2Result(
        decision=dec.index(best),
        cost=float(met.cost[best]),
        feasible=feasible,
        front_size=len(front),
        time=time.perf_counter() - start,
        evaluations=int(res.algorithm.evaluator.n_eval),
        metrics=met.index(best),
        front=dec,
        front_cost=cost,
        reachable=problem.reachable,
    )


def slot_seed(seed: int, t: int) -> int:
    """The NSGA-II seed of slot ``t`` of a run with base ``seed`` (deterministic)."""
    return int(np.random.SeedSequence([int(seed), int(t)]).generate_state(1)[0])


def nsga2_policy(
    config: NSGA2Config | None = None, seed: int = 0
) -> Callable[[Scenario, State], Decision]:
    """A ``policy(sc, state) -> Decision`` for :func:`uavopt.rollout.run_episode`: one
    :func:`nsga2_slot` per slot, seeded by :func:`slot_seed` of ``seed`` and
    ``state.t``, so an episode reproduces. Unbatched states only."""
    config = NSGA2Config() if config is None else config

    def policy(sc: Scenario, state: State) -> Decision:
        return nsga2_slot(sc, state, config, seed=slot_seed(seed, int(state.t))).decision

    return policy
