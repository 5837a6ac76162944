"""``uavopt compare``: every policy and reference on the same seeds, one table.

    uavopt compare --scenario calibrated-v1 --seeds 0-2 --out results/
    uavopt compare --quick                 # 30 slots, seeds 0-1, no planner: ~2 min

Runs the heuristics (all-local, greedy, k-means hover at z_min and at z_max), per-slot
NSGA-II, MPC, the clairvoyant planner, the shipped learned policies and the certified
horizon lower bound (:func:`solvers.horizon_lower_bound`) on the same seeds, and prints
one row per policy: mean ± 95 % confidence half-width (Student t over seeds) of the
return, Σ C(t), latency, energy, δ, sem_ok, violations, the gap to the bound ((Σ C −
bound) / |Σ C|, certified) and the wall time. The planner and MPC are references
(achieved costs), the bound the only certified number. Writes
``<scenario>_compare_<id>.csv`` (one row per policy and seed), ``..._summary.csv`` and
``..._compare.png``; finished episodes are kept and reused by the same command.
"""

import argparse
from typing import Any

import numpy as np

import uavopt
from uavopt.io import save_figure

from .episodes import SUMMARY_COLUMNS as COLUMNS
from .episodes import episode_key, episode_summary, summarize_episodes
from .result import Status

__all__ = ["register"]


def _methods(args: argparse.Namespace, sc: uavopt.Scenario) -> list[str]:
    from uavopt import methods

    shipped = uavopt.policies.learned_policy_names()
    learned = uavopt.policies.compared_learned_policies() or shipped[:1]
    registered = [m for m in methods.names() if methods.get(m).compare]
    if args.quick:
        registered = [m for m in registered if methods.get(m).quick]
    if args.methods is None:  # (an empty --methods names nothing: refused below)
        fits = []
        for m in learned:  # the shipped policies that serve this scenario's N and M
            try:
                uavopt.policies.resolve_policy(m, sc)
                fits.append(m)
            except ValueError as exc:
                if not args.quiet:
                    print(f"compare: leaving out {m}: {exc}")
        return [*registered, *fits]
    chosen = [m for m in args.methods.split(",") if m]
    from uavopt.clitools import distinct, fail

    for m in chosen:
        if m in methods.names():
            continue
        try:  # a shipped policy, a run folder, a policy file or a module:attribute object
            uavopt.policies.resolve_policy(m, sc)
        except (FileNotFoundError, ValueError) as exc:
            fail(f"--methods: {m!r}: {exc} (or a registered method: {methods.describe()})")
    distinct(chosen, "--methods")  # a method twice: one row twice, its spread 0
    return chosen


def _quick_note(args: argparse.Namespace, given: dict[str, bool], methods: list[str]) -> str:
    """What ``--quick`` changed, as the header says it: a flag given explicitly
    (``given``: --horizon, --seeds, --methods) keeps its value and is named so."""
    if not args.quick:
        return ""
    parts = [text for flag, text in (("--horizon", "30 slots"), ("--seeds", "seeds 0-1"),
             ("--methods", "no planner")) if not given[flag]]  # fmt: skip
    if "nsga2" in methods:
        parts.append("a small NSGA-II")
    kept = ", ".join(flag for flag, was in given.items() if was)
    if not parts:
        return f" (--quick changes nothing here: {kept} as given)"
    return f" (--quick: {', '.join(parts)}" + (f"; {kept} as given)" if kept else ")")


def _plot(path, sc, horizon, summary, bound) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    names = [r["method"] for r in summary]
    ax.bar(range(len(names)), [r["cost"] for r in summary],
           yerr=[r["cost_ci95"] for r in summary], color="0.55", capsize=3)  # fmt: skip
    ax.axhline(bound, color="C3", lw=1.2, ls="--", label="horizon lower bound (certified)")
    ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("Σ C(t), mean ± 95 % CI (lower is better)")
    ax.set_title(f"{sc.name}, {horizon} slots", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import (
        cached_episodes,
        episodes_dir,
        episodes_from_args,
        output_dir,
        run_name,
        scenario_from_args,
    )
    from uavopt.io import format_table, write_csv

    from .horizon_bound import episode_gap

    sc = scenario_from_args(args)
    given = {"--horizon": args.horizon is not None, "--seeds": bool(args.seeds),
             "--methods": args.methods is not None}  # fmt: skip
    if args.quick:
        args.seeds = args.seeds or "0-1"
        args.horizon = 30 if args.horizon is None else args.horizon  # 0 is refused
    args.seeds = args.seeds or "0-2"
    seeds, horizon = episodes_from_args(args, sc)
    methods = _methods(args, sc)
    out = output_dir(args.out)
    from .config import NSGA2Config, PlannerConfig

    options = {"nsga2": NSGA2Config(pop_size=20, n_gen=10) if args.quick else NSGA2Config(),
               "planner": PlannerConfig()}  # fmt: skip
    if not args.quiet:
        print(f"compare on {sc.name}: {horizon} slots, seeds {args.seeds}; "
              f"{', '.join(methods)}" + _quick_note(args, given, methods))  # fmt: skip
    rows: list[dict[str, Any]] = []
    opts = {k: repr(v) for k, v in options.items()}  # the summary files' name only
    for method in methods:
        # the key (uavopt.cache.result_key): scenario, method, horizon, the options
        # the method reads, a learned policy's file bytes and the code
        key = episode_key(sc, method, horizon, options)
        # a policy path names its folder by its tag (no separators in a file name)
        tag = uavopt.policies.policy_tag(method)
        ep_dir = episodes_dir(out, f"{sc.name}_compare_{tag}_{key}")

        def one(seed: int, progress: Any, method: str = method) -> dict[str, Any]:
            return episode_summary(sc, method, seed, horizon, options, progress)

        rows += cached_episodes(ep_dir, seeds, horizon, one, desc=method, quiet=args.quiet,
                                numbers=(*COLUMNS, "time"))  # fmt: skip
    bounds = _bounds(sc, seeds, horizon, args.bound_positions, args.quiet)
    for r in rows:
        b = bounds[r["seed"]]
        r["horizon_bound"] = b
        r["bound_positions"] = args.bound_positions  # the position bound's boxes (0: off)
        # no gap where the episode broke a constraint the bound keeps (docs/bounds.md)
        r["gap_to_bound"], r["gap_note"] = episode_gap(r["cost"], b, r)
    # how the episodes ended (solvers.result.Status values; "limit" or "failed" on a
    # seed is said on screen below the table)
    summary = summarize_episodes(rows, by=("method",), columns=(*COLUMNS, "gap_to_bound", "time"))
    for entry in summary:
        mine = [r for r in rows if r["method"] == entry["method"]]
        broken = [r["gap_note"] for r in mine if r["gap_note"]]
        entry["gap_note"] = (f"no gap to the bound: {len(broken)} of {len(mine)} episodes "
                             f"broke constraints it keeps ({'; '.join(sorted(set(broken)))})"
                             if broken else "")  # fmt: skip
    bound_mean = float(np.mean(list(bounds.values())))
    # the bound's own setting names the files too (it changes the gap column)
    extra = (args.bound_positions,) if args.bound_positions else ()
    stem = run_name(f"{sc.name}_compare", sc.to_dict(), methods, horizon, seeds, opts, *extra)
    write_csv(out / f"{stem}.csv", rows)
    write_csv(out / f"{stem}_summary.csv", summary)
    png = out / f"{stem}_compare.png"
    _plot(png, sc, horizon, summary, bound_mean)
    if not args.quiet:
        shown = []
        for e in summary:
            cell = {"policy": e["method"]}
            for col in (*COLUMNS, "gap_to_bound", "time"):
                fmt = ".1%" if col in ("gap_to_bound", "sem_ok") else ".4g"
                cell[col] = f"{format(e[col], fmt)} ± {format(e[col + '_ci95'], fmt)}"
            shown.append(cell)
        print(format_table(shown))
        for e in summary:
            if e["gap_note"]:
                print(f"{e['method']}: {e['gap_note']}")
        for e in summary:
            if set(e["status"].split(";")) - {Status.OPTIMAL, Status.FEASIBLE}:
                print(f"{e['method']}: episodes ended {e['status']} (see the status column "
                      "of the per-seed CSV)")  # fmt: skip
        print(f"horizon lower bound (certified: every episode meeting the constraints it "
              f"keeps is above it, docs/bounds.md): Σ C = "
              f"{bound_mean:.4g} (mean over seeds); planner and MPC are references")  # fmt: skip
    for path in (out / f"{stem}.csv", out / f"{stem}_summary.csv", png):
        print(f"wrote {path}")


def _bounds(
    sc: uavopt.Scenario, seeds: list[int], horizon: int, position_nodes: int, quiet: bool
) -> dict[int, float]:
    """The horizon bound of every seed (with the position bound where asked, and a
    bar over its slots)."""
    from tqdm import tqdm

    from .horizon_bound import horizon_lower_bound

    if not position_nodes:
        return {s: horizon_lower_bound(sc, s, horizon).bound for s in seeds}
    out = {}
    with tqdm(total=len(seeds) * horizon, desc="position bound", unit="slot",
              disable=quiet, leave=False) as bar:  # fmt: skip
        for s in seeds:
            out[s] = horizon_lower_bound(sc, s, horizon, progress=bar.update,
                                         position_nodes=position_nodes).bound  # fmt: skip
    return out


def register(sub: Any) -> None:
    """Add ``compare`` to the ``uavopt`` command's subparsers."""
    from uavopt import methods

    p = sub.add_parser(
        "compare",
        help="every heuristic, solver, learned policy and the certified bound, one table",
        description=__doc__.split("\n\n")[2],
    )
    from uavopt.clitools import nonnegative_int, scenario_flags

    scenario_flags(p)
    p.add_argument("--seeds", help="N, A-B or a comma list (default 0-2; --quick 0-1)")
    p.add_argument("--horizon", type=int, help="slots per episode (default T; --quick 30)")
    p.add_argument(
        "--methods",
        help="comma list (default: all; see the description) of registered methods ("
        + methods.describe()
        + "), shipped policies, run folders, policy files, package.module:attribute objects",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="30 slots, seeds 0-1, no planner, a small NSGA-II (stated on screen); "
        "--horizon, --seeds and --methods given with it keep their values",
    )
    p.add_argument(
        "--bound-positions",
        type=nonnegative_int,
        default=0,
        metavar="NODES",
        help="also bound each slot by the position bound (docs/bounds.md) with this "
        "budget of boxes per UAV, and keep the larger: tighter where interference "
        "depends on the positions (paper-v1), a few seconds a slot (default 0: off)",
    )
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    p.set_defaults(func=_cmd)
