"""Whole episodes of any solver or heuristic, as rows and paths: the library behind
``uavopt solve``, the benchmarks and the notebooks.

:func:`solve_episode` runs one episode of a method of :data:`METHODS` and returns the
per-episode row (the columns of :func:`uavopt.rollout.summarize` plus the method's
own), the per-slot rows and the paths.
"""

import json
import time
from typing import Any

import uavopt
from uavopt.rollout import run_episode, summarize

from .result import Status

__all__ = [
    "COMPLETED_FLIGHTS",
    "METHODS",
    "OPTIONS_READ",
    "SUMMARY_COLUMNS",
    "episode_key",
    "episode_summary",
    "is_learned",
    "options_used",
    "solve_episode",
]

#: ``--method`` choices and what each is.
METHODS = {
    "greedy": "heuristic: best-SINR offloading, equal shares, hover",
    "kmeans": "heuristic: hover over k-means centroids of the MTs, greedy offloading",
    "nsga2": "per-slot NSGA-II (pymoo), the paper's baseline",
    "planner": "CasADi/IPOPT trajectory plan over the horizon, CLAIRVOYANT (knows the "
    "MT motion and tasks in advance), completed slot by slot with solve_slot",
    "mpc": "causal receding-horizon CasADi planner (MTs at constant velocity, mean "
    "tasks), completed slot by slot with solve_slot",
    "kmeans-completed": "k-means hover's flight, completed slot by slot with solve_slot "
    "like mpc (--completion): the per-slot decisions without any planning",
    "kmeans-high-completed": "kmeans-high's flight (k-means hover at z_max), completed "
    "slot by slot with solve_slot like kmeans-completed",
}

#: the solver options each method reads (``uavopt solve``'s file keys and a sweep's
#: job files name only these, so that other options leave its rows alone)
OPTIONS_READ = {"nsga2": ("nsga2",), "mpc": ("planner",), "planner": ("planner",),
                "kmeans-completed": ("planner",),
                "kmeans-high-completed": ("planner",)}  # fmt: skip

#: the heuristic whose recorded path each ``*-completed`` method completes
COMPLETED_FLIGHTS = {
    "kmeans-completed": uavopt.policies.kmeans_hover,
    "kmeans-high-completed": uavopt.policies.kmeans_high,
}


#: The per-episode numbers :func:`episode_summary` returns (besides method and seed).
SUMMARY_COLUMNS = ("return", "cost", "latency", "energy", "similarity", "sem_ok", "violations")


def is_learned(method: str) -> bool:
    """Whether ``method`` is a policy other than a heuristic (a shipped name, a run
    folder, a policy file or a template of one, a ``package.module:attribute``
    object), not a heuristic of
    :data:`uavopt.policies.POLICIES` or a solver of :data:`METHODS`."""
    return method not in METHODS and method not in uavopt.policies.POLICIES


def options_used(method: str, options: dict[str, Any] | None) -> dict[str, Any]:
    """The options of ``options`` that ``method`` reads (:data:`OPTIONS_READ`), each
    its config's default where ``options`` has none, as :func:`episode_summary` runs
    them: what the method's results depend on, for their cache key."""
    from .config import NSGA2Config, PlannerConfig

    full = {"nsga2": NSGA2Config(), "planner": PlannerConfig(), **(options or {})}
    return {k: full[k] for k in OPTIONS_READ.get(method, ())}


def episode_key(
    sc: uavopt.Scenario,
    method: str,
    horizon: int,
    options: dict[str, Any] | None,
    seed: int | None = None,
    source: str | None = None,
) -> str:
    """:func:`uavopt.cache.result_key` of an episode of :func:`episode_summary`: the
    scenario, ``method``, horizon, the options it reads (:func:`options_used`), the
    seed (None: a folder of seeds) and, for a learned policy, the bytes of the file
    loaded (``source``, default ``method``; a template's file at this point)."""
    from uavopt.cache import result_key

    policy = (source or method) if is_learned(method) else None
    return result_key(sc, method, horizon, options_used(method, options), seed, policy)


def _plan_status(res: Any) -> str:
    """The row status of a planner's or MPC's result (a :class:`Status` value: its
    worst IPOPT outcome, :attr:`solvers.planner.PlanResult.status`). An interrupted
    IPOPT solve raises :class:`KeyboardInterrupt` in :func:`solvers.window_nlp.
    solve_window`, so an interrupted episode never becomes a row."""
    return Status(res.status).value


def episode_summary(
    sc: uavopt.Scenario,
    method: str,
    seed: int,
    horizon: int,
    options: dict[str, Any],
    progress: Any = None,
) -> dict[str, Any]:
    """One episode of a heuristic, a solver of :data:`METHODS` (with ``options`` as
    :func:`solve_episode` takes them; a missing one is its config's default) or a
    learned policy (a shipped name or a policy file, :func:`rl.policy.load_policy`),
    as ``{"method", "seed", *SUMMARY_COLUMNS, "time" [s], "status"}``: what
    ``uavopt compare`` and ``uavopt sweep`` tabulate (``status``: a :class:`Status`
    value, how the method's solve ended; see :func:`solve_episode`).

    Raises:
        ValueError: a learned policy trained for another N or M than ``sc``'s.
    """
    from .config import NSGA2Config, PlannerConfig

    start = time.perf_counter()
    options = {"nsga2": NSGA2Config(), "planner": PlannerConfig(), **(options or {})}
    if not is_learned(method):
        row, *_ = solve_episode(sc, method, seed, horizon, options, progress=progress)
    else:
        policy = uavopt.policies.resolve_policy(method, sc)
        row = run_episode(sc, policy, seed, horizon, progress=progress).summary
    out = {"method": method, "seed": seed, **{k: float(row[k]) for k in SUMMARY_COLUMNS}}
    out["time"] = time.perf_counter() - start
    out["status"] = row.get("status", Status.FEASIBLE.value)
    # the count of each broken constraint (v_<name>): which certified bounds apply
    # to the episode (solvers.horizon_bound.bound_note)
    out.update({k: int(v) for k, v in row.items() if k.startswith("v_")})
    return out


def solve_episode(
    sc: uavopt.Scenario,
    method: str,
    seed: int,
    horizon: int,
    options: dict[str, Any],
    progress: Any = None,
) -> tuple[dict[str, Any], list[dict[str, Any]], Any, Any, Any]:
    """One episode of ``method``: (row, per-slot rows, UAV path, MT path, planned path).

    ``options`` holds ``nsga2`` (an :class:`~solvers.nsga2.NSGA2Config`) and
    ``planner`` (a :class:`~solvers.planner.PlannerConfig`). The row has the
    :data:`uavopt.rollout.EPISODE_COLUMNS` and ``time`` [s], plus the planners'
    ``relaxed_cost``, ``slack_used``, ``plan_time``, ``complete_time``,
    ``ipopt_status`` (the set), ``ipopt_windows`` (each window's status, in order),
    ``ipopt_unsolved`` (windows that did not end ``Solve_Succeeded``, e.g. at the
    iteration cap), ``trajectory`` and ``candidates`` (the planner's guard, see
    :class:`~solvers.planner.PlannerConfig`) and ``clairvoyant``; the methods that
    complete slots with ``solve_slot`` (planner, mpc, kmeans-completed) also
    ``completion`` (``exact`` or ``greedy``). ``status`` (a :class:`Status` value)
    says how the method ended: ``feasible`` (every slot executed and evaluated by
    the model), or for the planners the result's own (``limit`` where an IPOPT
    solve stopped at its iteration cap, ``failed`` where one failed). A Ctrl-C
    raises :class:`KeyboardInterrupt`: no row for an interrupted episode.
    """
    start = time.perf_counter()
    row: dict[str, Any] = {"seed": seed, "scenario": sc.name, "method": method}
    planned = None
    if method in ("planner", "mpc"):
        from .planner import mpc, plan

        res = (plan if method == "planner" else mpc)(
            sc, seed, horizon, options["planner"], progress=progress
        )
        row.update(res.summary)
        row.update(
            status=_plan_status(res),
            completion=options["planner"].completion,
            clairvoyant=res.clairvoyant,
            relaxed_cost=res.relaxed_cost,
            slack_used=res.slack_used,
            plan_time=res.plan_time,
            complete_time=res.complete_time,
            ipopt_status=";".join(sorted(set(res.solver_status))),
            # per window, in order, and how many stopped short of IPOPT's tolerance
            ipopt_windows=";".join(res.solver_status),
            ipopt_unsolved=sum(st != "Solve_Succeeded" for st in res.solver_status),
            trajectory=res.trajectory,
            candidates=json.dumps(res.candidates, sort_keys=True),
        )
        slots, uav, mt, planned = res.slots, res.uav_path, res.mt_path, res.planned_path
    elif method in COMPLETED_FLIGHTS:
        from .planner import complete_path

        flight = COMPLETED_FLIGHTS[method]
        path = run_episode(sc, flight, seed, horizon, record=True).uav_path
        metrics, slots, uav, mt, spent = complete_path(
            sc, seed, path, horizon, options["planner"], progress
        )
        row.update(summarize(sc, metrics))
        row.update(complete_time=spent, completion=options["planner"].completion)
        row["status"] = Status.FEASIBLE.value
    else:
        if method == "nsga2":
            from .nsga2 import nsga2_policy

            policy = nsga2_policy(options["nsga2"], seed)
        else:
            policy = uavopt.policies.POLICIES[method]
        ep = run_episode(sc, policy, seed, horizon, record=True, progress=progress)
        row.update(ep.summary)
        row["status"] = Status.FEASIBLE.value
        slots, uav, mt = ep.slots, ep.uav_path, ep.mt_path
    row["time"] = time.perf_counter() - start
    return row, slots, uav, mt, planned
