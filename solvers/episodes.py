"""Whole episodes of any solver or heuristic, as rows and paths: the library behind
``uavopt solve``, the benchmarks and the notebooks.

:func:`solve_episode` runs one episode of a method of the registry
(:mod:`uavopt.methods`) and returns the per-episode row (the columns of
:func:`uavopt.rollout.summarize` plus the method's own), the per-slot rows and the
paths. The registry's solver entries name the runners here.
"""

import json
import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

import uavopt
from uavopt import rollout as _rollout
from uavopt.rollout import ci95, run_episode, summarize

from .result import Status

__all__ = [
    "SUMMARY_COLUMNS",
    "episode_key",
    "episode_summary",
    "is_learned",
    "kmeans_completed_episode",
    "kmeans_high_completed_episode",
    "mpc_episode",
    "nsga2_factory",
    "options_used",
    "planner_episode",
    "solve_episode",
    "summarize_episodes",
]


#: The per-episode numbers summarised over seeds (:data:`uavopt.rollout.SUMMARY_COLUMNS`).
SUMMARY_COLUMNS = _rollout.SUMMARY_COLUMNS


def summarize_episodes(
    rows: Iterable[dict[str, Any]],
    by: Sequence[str] = ("method",),
    columns: Sequence[str] = (*SUMMARY_COLUMNS, "time"),
    ranges: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """Per-episode rows summarised over their seeds, one entry per group of equal
    ``by`` values, in the order the groups are first seen: what ``uavopt compare``,
    ``uavopt sweep`` and ``uavopt reproduce`` print and write.

    Each entry has the ``by`` values, ``seeds`` (the rows in the group), ``status``
    (the distinct statuses of its episodes, sorted and ``;``-joined), and for every
    column of ``columns`` and ``ranges`` its mean and ``<col>_ci95`` (95 %
    half-width, Student t over the seeds, :func:`uavopt.rollout.ci95`); the columns
    of ``ranges`` also ``<col>_min`` and ``<col>_max``. NaN entries (an episode with
    no gap) make the mean NaN: they are not dropped.
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in by), []).append(r)
    out = []
    for key, mine in groups.items():
        entry: dict[str, Any] = dict(zip(by, key, strict=True))
        entry["seeds"] = len(mine)
        entry["status"] = ";".join(sorted({str(r.get("status", "")) for r in mine}))
        for col in (*columns, *ranges):
            vals = np.array([r[col] for r in mine], float)
            entry[col] = float(vals.mean())
            entry[f"{col}_ci95"] = ci95(vals)
            if col in ranges:
                entry[f"{col}_min"], entry[f"{col}_max"] = float(vals.min()), float(vals.max())
        out.append(entry)
    return out


def is_learned(method: str) -> bool:
    """Whether ``method`` is a policy other than a registered method (a shipped name,
    a run folder, a policy file or a template of one, a ``package.module:attribute``
    object), not a heuristic or solver of :mod:`uavopt.methods`."""
    from uavopt import methods

    return not methods.is_registered(method)


def options_used(method: str, options: dict[str, Any] | None) -> dict[str, Any]:
    """The options of ``options`` that ``method`` reads (its registry entry's
    ``options``), each its config's default where ``options`` has none, as
    :func:`episode_summary` runs them: what the method's results depend on, for
    their cache key."""
    from uavopt import methods

    from .config import NSGA2Config, PlannerConfig

    full = {"nsga2": NSGA2Config(), "planner": PlannerConfig(), **(options or {})}
    read = methods.get(method).options if methods.is_registered(method) else ()
    return {k: full[k] for k in read}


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
    """One episode of a registered method (:mod:`uavopt.methods`, with ``options`` as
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
    from uavopt import methods

    start = time.perf_counter()
    entry = methods.get(method)
    if entry.episode is not None:
        own, slots, uav, mt, planned = entry.run(sc, seed, horizon, options, progress)
        ids = {"seed": seed, "scenario": sc.name, "method": method}
        row = {**ids, **{k: v for k, v in own.items() if k not in ids}}
    else:
        policy = entry.make_policy(options, seed)
        ep = run_episode(sc, policy, seed, horizon, record=True, progress=progress)
        row = {"seed": seed, "scenario": sc.name, "method": method, **ep.summary}
        row["status"] = Status.FEASIBLE.value
        slots, uav, mt, planned = ep.slots, ep.uav_path, ep.mt_path, None
    row["time"] = time.perf_counter() - start
    return row, slots, uav, mt, planned


def nsga2_factory(options: dict[str, Any], seed: int) -> Any:
    """The registry's ``nsga2`` policy: per-slot NSGA-II with ``options["nsga2"]``
    (default :class:`~solvers.config.NSGA2Config`), its generator from ``seed``."""
    from .config import NSGA2Config
    from .nsga2 import nsga2_policy

    return nsga2_policy(options.get("nsga2") or NSGA2Config(), seed)


def _planned_episode(
    clairvoyant: bool, sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any
) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    from .config import PlannerConfig
    from .planner import mpc, plan

    cfg = options.get("planner") or PlannerConfig()
    res = (plan if clairvoyant else mpc)(sc, seed, horizon, cfg, progress=progress)
    row = dict(res.summary)
    row.update(
        status=_plan_status(res),
        completion=cfg.completion,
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
    return row, res.slots, res.uav_path, res.mt_path, res.planned_path


def planner_episode(
    sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any = None
) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    """The registry's ``planner``: :func:`solvers.planner.plan` (clairvoyant)."""
    return _planned_episode(True, sc, seed, horizon, options, progress)


def mpc_episode(
    sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any = None
) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    """The registry's ``mpc``: :func:`solvers.planner.mpc` (causal)."""
    return _planned_episode(False, sc, seed, horizon, options, progress)


def _completed_episode(
    flight: Any, sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any
) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    from .config import PlannerConfig
    from .planner import complete_path

    cfg = options.get("planner") or PlannerConfig()
    path = run_episode(sc, flight, seed, horizon, record=True).uav_path
    metrics, slots, uav, mt, spent = complete_path(sc, seed, path, horizon, cfg, progress)
    row = dict(summarize(sc, metrics))
    row.update(complete_time=spent, completion=cfg.completion, status=Status.FEASIBLE.value)
    return row, slots, uav, mt, None


def kmeans_completed_episode(
    sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any = None
) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    """The registry's ``kmeans-completed``: k-means hover's recorded path, completed
    slot by slot with ``solve_slot`` (:func:`solvers.planner.complete_path`)."""
    return _completed_episode(uavopt.policies.kmeans_hover, sc, seed, horizon, options, progress)


def kmeans_high_completed_episode(
    sc: Any, seed: int, horizon: int, options: dict[str, Any], progress: Any = None
) -> tuple[dict[str, Any], Any, Any, Any, Any]:
    """The registry's ``kmeans-high-completed``: as ``kmeans-completed`` with
    ``kmeans-high``'s path."""
    return _completed_episode(uavopt.policies.kmeans_high, sc, seed, horizon, options, progress)
