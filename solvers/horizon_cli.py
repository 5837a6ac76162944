"""``uavopt solve``: whole episodes solved by a heuristic or a horizon solver.

    uavopt solve --scenario calibrated-v1 --method planner --seeds 0-2 --out results/

Methods: ``greedy`` and ``kmeans`` (the heuristics of :mod:`uavopt.policies`),
``nsga2`` (per-slot NSGA-II, :mod:`solvers.nsga2`), ``planner`` (the clairvoyant
CasADi planner) and ``mpc`` (the causal receding-horizon planner),
:mod:`solvers.planner`. Writes, in ``--out``:

- ``<scenario>_<method>_<id>.csv``: one row per episode (``<id>``: 8 hex digits of
  the run's identity, the scenario, method, horizon, options and seeds, so that two
  different runs never write the same file), the columns of ``uavopt simulate``
  (``cost`` = Σ_t C(t); ``latency`` is the mean per task, ``energy`` the mean
  E_total per slot) plus the method's own (planning time, relaxed cost, …),
  ``status`` (how the solve ended: feasible, limit, failed; docs/cache.md) and
  ``key``, the episodes' cache key (:func:`uavopt.cache.result_key`);
- ``episodes/<scenario>_<method>_<key>/seed_<s>.json`` (the episode) and
  ``seed_<s>_slots.csv`` / ``.json`` (one row per slot: cost, reward, similarity,
  latency, energy, …), written atomically; a rerun of the same command (same scenario,
  method, options, horizon and code: ``key``) reuses them, so an interrupted run
  resumes without recomputing finished seeds;
- ``<scenario>_<method>_<id>_seed<s>_paths.png``: the first seed's trajectories, and
  ``<scenario>_<method>_<id>_scenario.toml``, the scenario that ran; each file written
  is named on screen.

Registered as a plugin of the ``uavopt`` command (entry point group ``uavopt.commands``).
"""

import argparse
import json
from typing import Any

import uavopt
from uavopt.io import atomic_write_text, write_csv

from .episodes import episode_key, solve_episode

__all__ = ["register", "solve_episode"]  # the last re-exported from .episodes

SCREEN = ["seed", "cost", "latency", "energy", "similarity", "sem_ok", "violations", "time",
          "status"]  # fmt: skip


def _options(args: argparse.Namespace) -> dict[str, Any]:
    from uavopt.clitools import fail

    from .config import NSGA2Config, PlannerConfig

    completion = args.completion
    if completion == "auto":  # the reference completes exactly; MPC fast enough for 10x real time
        completion = "exact" if args.method == "planner" else "greedy"
    try:
        nsga = NSGA2Config(pop_size=args.pop_size, n_gen=args.generations)
        planner = PlannerConfig(
            window=args.window,
            replan_every=args.replan_every,
            completion=completion,
            max_iter=args.max_iter,
            mpc_starts=tuple(s.strip() for s in args.mpc_starts.split(",") if s.strip()),
        )
    except ValueError as exc:
        message = str(exc)
        for field, flag in _FLAGS.items():
            message = message.replace(field, flag)
        fail(message)
    return {"nsga2": nsga, "planner": planner}


#: Config fields as the flags that set them, for error messages.
_FLAGS = {
    "PlannerConfig.replan_every": "--replan-every",
    "PlannerConfig.window": "--window",
    "PlannerConfig.max_iter": "--max-iter",
    "PlannerConfig.mpc_starts": "--mpc-starts",
    "pop_size": "--pop-size",
    "n_gen": "--generations",
}


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import (
        cached_episodes,
        episodes_dir,
        episodes_from_args,
        output_dir,
        plot_paths,
        report_episodes,
        run_name,
        scenario_from_args,
    )

    sc = scenario_from_args(args)
    seeds, horizon = episodes_from_args(args, sc)
    options = _options(args)
    # the key (uavopt.cache.result_key) covers the scenario, method, horizon, the
    # options the method reads, as data, and the code (package version, source hash)
    key = episode_key(sc, args.method, horizon, options)
    out = output_dir(args.out)
    tag = f"{sc.name}_{args.method}"
    ep_dir = episodes_dir(out, f"{tag}_{key}")
    # the summary files: what was asked (not the code, so a new version rewrites them)
    from .episodes import options_used

    name = run_name(tag, sc.to_dict(), horizon, options_used(args.method, options), seeds)
    toml = out / f"{name}_scenario.toml"
    atomic_write_text(toml, uavopt.dump_scenario(sc))
    print(f"wrote {toml}")
    if args.method == "planner" and not args.quiet:
        print("planner: clairvoyant reference (knows MT motion and tasks in advance)")

    def one(seed: int, progress: Any) -> dict[str, Any]:
        row, slots, uav, mt, planned = solve_episode(
            sc, args.method, seed, horizon, options, progress=progress
        )
        row["key"] = key  # which options made it (episodes/<tag>_<key>/)
        write_csv(ep_dir / f"seed_{seed}_slots.csv", slots)
        atomic_write_text(ep_dir / f"seed_{seed}_slots.json", json.dumps(slots))
        if seed == seeds[0]:
            png = out / f"{name}_seed{seed}_paths.png"
            title = f"{sc.name}, {args.method}, seed {seed}, {horizon} slots"
            plot_paths(png, sc, uav, mt, title, planned=planned)
            print(f"wrote {png} (the first seed's paths)")
        return row

    rows = cached_episodes(
        ep_dir, seeds, horizon, one, desc=f"solve {args.method}", quiet=args.quiet,
        numbers=("cost", "return", "latency", "energy", "similarity", "violations", "time"),
    )  # fmt: skip
    report_episodes(
        rows,
        out / f"{name}.csv",
        f"scenario {sc.name}, method {args.method}, {horizon} slots per episode",
        SCREEN,
        args.quiet,
    )


def register(sub: Any) -> None:
    """Add ``solve`` to the ``uavopt`` command's subparsers."""
    from uavopt import methods

    names = methods.names()
    p = sub.add_parser(
        "solve",
        help="solve whole episodes: heuristics, NSGA-II, the CasADi planner or MPC",
        description="methods (--method, uavopt.methods):\n"
        + "\n".join(f"  {n} ({methods.get(n).kind}): {methods.get(n).summary}" for n in names),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    from uavopt.clitools import positive_int, scenario_flags

    scenario_flags(p)
    p.add_argument("--method", choices=names, default="planner")
    p.add_argument("--seeds", default="0-2", help="N, A-B or a comma list (default 0-2)")
    p.add_argument("--horizon", type=int, help="slots per episode (default: the scenario's T)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    g = p.add_argument_group("nsga2")
    from .config import NSGA2Config, PlannerConfig

    nsga, plan = NSGA2Config(), PlannerConfig()  # the defaults are the configs' own
    g.add_argument("--pop-size", type=int, default=nsga.pop_size,
                   help=f"population (default {nsga.pop_size})")  # fmt: skip
    g.add_argument("--generations", type=positive_int, default=nsga.n_gen,
                   help=f"generations (default {nsga.n_gen})")  # fmt: skip
    g = p.add_argument_group("planner and mpc")
    g.add_argument("--window", type=positive_int, default=plan.window,
                   help=f"MPC window H [slots] (default {plan.window})")  # fmt: skip
    g.add_argument("--replan-every", type=positive_int, default=plan.replan_every,
                   help=f"MPC re-planning period (default {plan.replan_every} slots)")  # fmt: skip
    g.add_argument(
        "--completion",
        choices=["auto", "exact", "greedy"],
        default="auto",
        help="slot completion by solve_slot: exact or greedy (default auto: exact for "
        "planner, greedy for mpc)",
    )
    g.add_argument("--mpc-starts", default=",".join(plan.mpc_starts),
                   help="warm starts of each MPC re-plan, the better plan kept: shift "
                   "(the previous plan), heuristic (k-means' path), or both (default "
                   f"{','.join(plan.mpc_starts)})")  # fmt: skip
    g.add_argument("--max-iter", type=positive_int, default=plan.max_iter,
                   help=f"IPOPT iterations per solve (default {plan.max_iter})")  # fmt: skip
    p.set_defaults(func=_cmd)
