"""The solvers' configurations, free of CasADi and pymoo imports.

:class:`PlannerConfig` (the clairvoyant planner and MPC, :mod:`solvers.planner`) and
:class:`NSGA2Config` (the per-slot NSGA-II, :mod:`solvers.nsga2`) live here so that the
command line reads its defaults from their fields (``uavopt solve --help``) without
loading the solvers; the solver modules re-export them.
"""

from dataclasses import dataclass

from uavopt.policies import POLICIES

__all__ = ["COMPLETIONS", "LINEAR_SOLVERS", "NSGA2Config", "PlannerConfig"]

COMPLETIONS = ("exact", "greedy")
#: IPOPT linear solvers; only MUMPS ships with every CasADi wheel (SPRAL with some,
#: the HSL ones need a separately installed library).
LINEAR_SOLVERS = ("mumps", "spral", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso")


@dataclass(frozen=True)
class PlannerConfig:
    """Options of the planners (documented defaults).

    Attributes:
        slack_weight: cost ρ_s per unit of δ(t) shortfall per slot in the relaxed
            program (a slot's whole C(t) is O(0.1), so 10 makes the slack a last
            resort).
        max_iter: IPOPT iteration limit, the only limit of a window solve (no
            clock: a plan does not depend on the machine's load); a window that
            reaches it makes the episode's status ``limit``
            (``solvers.planner.PlanResult.status``).
        tol: IPOPT's relative convergence tolerance (``acceptable_tol`` is 100×).
        linear_solver: IPOPT's sparse linear solver; ``"mumps"`` ships with CasADi.
        separation_margin: extra metres added to d_min in the program, so that the
            completed flight keeps d_min after IPOPT's constraint tolerance.
        speed_eps: smoothing [m/s] of v³ at hover (:func:`casadi_model.propulsion_power`).
        completion: ``"exact"`` (:func:`solvers.solve_slot` branch and bound) or
            ``"greedy"`` (its rounding + exact allocation, no search).
        completion_time_limit: per-slot wall-time limit [s] of the exact completion
            (``None``: none); when hit, the best decision so far is used. A time
            limit makes results depend on the machine's load, hence the default
            node limit instead.
        completion_node_limit: per-slot limit on the relaxations of the exact
            completion (deterministic; ``None``: none). The slot's status then says
            ``"feasible"`` rather than ``"optimal"`` where it stopped the search.
        segment: the clairvoyant planner solves the horizon in consecutive segments
            of this many slots [slots], each planned together with the next
            ``lookahead`` slots (whose plan is then redone by the next segment);
            ``None``: one program over the whole horizon (slow beyond ~50 slots on
            a laptop-class CPU, see ``benchmarks/horizon_solvers.py``).
        lookahead: slots planned beyond each segment [slots].
        window: MPC window H [slots].
        replan_every: MPC re-planning period k [slots].
        mpc_starts: the warm starts of each MPC re-plan after the first: ``"shift"``
            (the previous window's solution shifted by k slots) and ``"heuristic"``
            (k-means hover's path and offloading on the predicted MTs, as the first
            re-plan uses); each start is solved and the plan with the lower relaxed
            objective plus slack penalty is kept. Both is the default: the window NLP
            is local, and the shifted start alone can stay in a poor optimum for the
            whole episode (calibrated-v1 with M = 8, seed 1: return -150 against
            k-means' -69, +31 with both starts; docs/history.md). ``("shift",)``
            is the single-start MPC of earlier versions, about half the time.
        horiz_eps: smoothing [m] of the elevation angle right below a UAV
            (:func:`casadi_model.a2g_channel`): θ moves by < 1° at ρ = 0, z = 60 m.
        position_scale: the program's position unit [m]; positions enter IPOPT as
            q / position_scale so that they and the offloading variables are O(1).
        objective_scale: IPOPT's ``obj_scaling_factor`` (> 0).
        acceptable_iter: IPOPT's ``acceptable_iter``: stop after this many
            consecutive iterations within ``acceptable_tol``.
        baselines: heuristics of :data:`uavopt.policies.POLICIES` that guard the
            clairvoyant planner (:func:`plan`): the best of them on the episode (by
            return) warm-starts its windows, and its episode, as run and with its
            trajectory completed like the plan, compete with the completed plan;
            the planner returns the best of the three, so it is never worse than
            these heuristics on the episode. ``()``: plan alone, k-means warm start.
    """

    slack_weight: float = 10.0
    max_iter: int = 150
    tol: float = 1e-6
    linear_solver: str = "mumps"
    separation_margin: float = 0.5
    speed_eps: float = 1e-3
    completion: str = "exact"
    completion_time_limit: float | None = None
    completion_node_limit: int | None = 30
    window: int = 10
    replan_every: int = 5
    mpc_starts: tuple[str, ...] = ("shift", "heuristic")
    segment: int | None = 5
    lookahead: int = 5
    position_scale: float = 100.0
    objective_scale: float = 1.0
    acceptable_iter: int = 15
    horiz_eps: float = 1.0
    baselines: tuple[str, ...] = ("kmeans", "all-local", "greedy")

    def __post_init__(self) -> None:
        checks = {
            "slack_weight": self.slack_weight > 0,
            "max_iter": self.max_iter >= 1,
            "tol": self.tol > 0,
            "separation_margin": self.separation_margin >= 0,
            "speed_eps": self.speed_eps >= 0,
            "horiz_eps": self.horiz_eps >= 0,
            "window": self.window >= 1,
            "replan_every": 1 <= self.replan_every,
            "segment": self.segment is None or self.segment >= 1,
            "lookahead": self.lookahead >= 0,
            "position_scale": self.position_scale > 0,
            "objective_scale": self.objective_scale > 0,
            "acceptable_iter": self.acceptable_iter >= 1,
            "replan_every (must be <= window)": self.replan_every <= self.window,
            "completion_node_limit": self.completion_node_limit is None
            or self.completion_node_limit >= 1,
            "mpc_starts (a non-empty subset of shift, heuristic)": bool(self.mpc_starts)
            and set(self.mpc_starts) <= {"shift", "heuristic"},
        }
        for name, ok in checks.items():
            if not ok:
                field_name = name.split(" ")[0]
                raise ValueError(
                    f"PlannerConfig.{name} is out of range: {getattr(self, field_name)}"
                )
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(
                f"PlannerConfig.linear_solver must be one of {LINEAR_SOLVERS}, "
                f"got {self.linear_solver!r}"
            )
        if self.completion not in COMPLETIONS:
            raise ValueError(
                f"PlannerConfig.completion must be one of {COMPLETIONS}, got {self.completion!r}"
            )
        if self.completion_time_limit is not None and not self.completion_time_limit > 0:
            raise ValueError("PlannerConfig.completion_time_limit must be > 0 or None")
        unknown = [b for b in self.baselines if b not in POLICIES]
        if unknown or isinstance(self.baselines, str):
            raise ValueError(
                f"PlannerConfig.baselines must be a tuple of {tuple(POLICIES)}, "
                f"got {self.baselines!r}"
            )


@dataclass(frozen=True)
class NSGA2Config:
    """Hyper-parameters of the per-slot NSGA-II (the seed is an argument of
    :func:`nsga2_slot` / :func:`nsga2_policy`, not part of the configuration).

    Attributes:
        pop_size: population size P.
        n_gen: generations (the initial population counts as the first).
        share_floor: added to every share gene before normalising, so a share is at
            least ``share_floor / (1 + share_floor)`` of an equal split's weight and
            never 0 (the ratio of largest to smallest weight is ≤ 1 + 1/share_floor).
        sbx_prob: SBX crossover probability.
        sbx_eta: SBX distribution index.
        pm_eta: polynomial-mutation distribution index.
        seed_hover: put the hover members (greedy offloading, all local; equal shares)
            into the initial population.
        eliminate_duplicates: pymoo's duplicate elimination of offspring.
        unreachable: where δ_th is out of reach in the slot (no offloading reaches
            it: the best-SINR one has the largest δ(t), and the flight does not
            change this slot's channel), ``"cheapest"`` drops the constraint
            δ(t) ≥ δ_th, so the search returns the front member of least C(t) that
            flies safely (the semantic penalty is a step: every decision pays it
            alike); ``"most_similar"`` keeps it, and pymoo's least violation then
            returns the member of largest δ(t), the seeded greedy hover member
            (what every slot of paper-v1 at M = 14 returned when δ_th was kept).
    """

    pop_size: int = 40
    n_gen: int = 30
    share_floor: float = 0.01
    sbx_prob: float = 0.9
    sbx_eta: float = 15.0
    pm_eta: float = 20.0
    seed_hover: bool = True
    eliminate_duplicates: bool = True
    unreachable: str = "cheapest"

    def __post_init__(self) -> None:
        if self.unreachable not in ("cheapest", "most_similar"):
            raise ValueError(
                f"unreachable must be 'cheapest' or 'most_similar', got {self.unreachable!r}"
            )
        if int(self.pop_size) != self.pop_size or self.pop_size < 2:
            raise ValueError(f"pop_size must be an integer >= 2, got {self.pop_size}")
        if int(self.n_gen) != self.n_gen or self.n_gen < 1:
            raise ValueError(f"n_gen must be an integer >= 1, got {self.n_gen}")
        if not self.share_floor > 0:
            raise ValueError(f"share_floor must be > 0 (shares must stay positive), got "
                             f"{self.share_floor}")  # fmt: skip
        if not 0 <= self.sbx_prob <= 1:
            raise ValueError(f"sbx_prob must lie in [0, 1], got {self.sbx_prob}")
        if not (self.sbx_eta > 0 and self.pm_eta > 0):
            raise ValueError(f"sbx_eta and pm_eta must be > 0, got {self.sbx_eta}, {self.pm_eta}")
