"""``uavopt sweep``: every method over scenario parameters, one figure per parameter.

    uavopt sweep --param n_mt=6,8,10,12,14 --param bw_uav=5e6,1e7,2e7 --seeds 0-2 \\
        --methods all-local,greedy,kmeans --out results/
    uavopt sweep --quick                     # n_mt 6,10,14, 30 slots, seeds 0-2

Each ``--param NAME=V1,V2,...`` is swept on its own around the scenario (``--scenario``,
``--set``); every (point, method, seed) is one episode (:mod:`solvers.sweep`), written
to its own file as soon as it ends, so an interrupted sweep resumes with the same
command. ``--backend ray`` runs the episodes as Ray tasks (``--address`` of a cluster,
else a local instance of ``--workers`` CPUs). Writes ``<scenario>_sweep_<id>.csv`` (one
row per episode), ``..._summary.csv`` (mean ± 95 % CI per point and method) and one
``..._<param>.png`` per swept parameter.
"""

import argparse
import time
from typing import Any

import uavopt

__all__ = ["register"]

#: What ``--quick`` sweeps: M over three values, 30 slots, two seeds, the heuristics.
QUICK = {"params": "n_mt=6,10,14", "seeds": "0-2", "horizon": 30,
         "methods": "all-local,greedy,kmeans"}  # fmt: skip
METRICS = ("return", "latency", "similarity", "energy")


def param_values(text: str) -> tuple[str, tuple[Any, ...]]:
    """``"n_mt=6,8,10"`` -> ("n_mt", (6, 8, 10)), each value read as TOML."""
    from uavopt.clitools import distinct, fail, parse_value

    name, sep, raw = text.partition("=")
    if not sep or not name.strip() or not raw.strip():
        fail(f"--param takes NAME=V1,V2,..., got {text!r}")
    values = tuple(parse_value(v) for v in raw.split(",") if v.strip())
    distinct(values, f"--param {name.strip()}")  # a value twice: one point counted twice
    return name.strip(), values


def check_methods(methods: tuple[str, ...]) -> None:
    """Exit with the unknown names and the choices unless every one of ``methods`` is a
    heuristic, a solver, a shipped learned policy, a policy file or run folder, a
    template of one with ``{value}`` or a ``package.module:attribute`` object, each
    named once."""
    from pathlib import Path

    from uavopt import methods as registry
    from uavopt.clitools import distinct, fail

    known = [*registry.names(), *uavopt.policies.learned_policy_names()]
    bad = [m for m in methods if m not in known and not m.endswith(".pt") and "{" not in m
           and not Path(m).exists() and not uavopt.policies.is_object_ref(m)]  # fmt: skip
    if bad:
        fail(f"--methods: {', '.join(bad)} unknown; choose among {', '.join(known)}, "
             "a policy .pt file or run folder, a template of one with {value}, or a "
             "package.module:attribute object")  # fmt: skip
    distinct(methods, "--methods")


def _cmd(args: argparse.Namespace) -> None:
    from uavopt.clitools import (
        distinct,
        episodes_from_args,
        fail,
        output_dir,
        run_name,
        scenario_from_args,
    )
    from uavopt.io import format_table, write_csv
    from uavopt.scenario import ScenarioError

    from .config import NSGA2Config, PlannerConfig
    from .sweep import SweepSpec, plot_sweep, run_sweep, summarize_sweep

    if args.quick:
        args.param = args.param or [QUICK["params"]]
        args.seeds = args.seeds or QUICK["seeds"]
        args.horizon = QUICK["horizon"] if args.horizon is None else args.horizon
        args.methods = QUICK["methods"] if args.methods is None else args.methods
    if not args.param:
        fail("--param NAME=V1,V2,... is required (or --quick)")
    base = scenario_from_args(args)
    pairs = [param_values(p) for p in args.param]
    distinct([name for name, _ in pairs], "--param")  # one --param per parameter
    params = dict(pairs)
    args.seeds = args.seeds or "0-2"
    seeds = tuple(episodes_from_args(args, base)[0])  # checks --seeds and --horizon
    asked = "all-local,greedy,kmeans" if args.methods is None else args.methods
    methods = tuple(m for m in asked.split(",") if m)  # an empty --methods: refused below
    check_methods(methods)
    if args.workers < 1:
        fail(f"--workers must be >= 1, got {args.workers}")
    options = {"nsga2": NSGA2Config(pop_size=20, n_gen=10) if args.quick else NSGA2Config(),
               "planner": PlannerConfig()}  # fmt: skip
    spec = SweepSpec(base, params, methods, seeds, args.horizon, options)
    try:
        for name, vals in params.items():
            for v in vals:
                spec.point(name, v)
    except ScenarioError as exc:
        fail(f"--param: {exc}")
    from .sweep import sweep_jobs

    try:  # every policy file read now: a missing or unreadable one named before any work
        sweep_jobs(spec)
    except (FileNotFoundError, ValueError) as exc:
        fail(f"--methods: {exc}")
    if args.backend == "ray" and args.address is not None:
        from .sweep import check_ray_address

        try:  # before any work: ray.init would retry for minutes
            check_ray_address(args.address)
        except ConnectionError as exc:
            fail(str(exc))
    out = output_dir(args.out)
    stem = run_name(f"{base.name}_sweep", base.to_dict(), params, methods, seeds, args.horizon)
    folder = out / "sweeps" / stem
    start = time.perf_counter()
    count = [0]

    def progress(job: Any, row: dict[str, Any]) -> None:
        count[0] += 1
        if not args.quiet:
            print(f"  {job.param}={job.value} {job.method} seed {job.seed}: return "
                  f"{row['return']:.4g} ({row['time']:.1f} s)", flush=True)  # fmt: skip

    if not args.quiet:
        print(f"sweep of {sc_text(base, params)}: {', '.join(methods)}; seeds "
              f"{args.seeds}; backend {args.backend}, {args.workers} worker(s); "
              f"files in {folder}")  # fmt: skip
    try:
        rows, notes = run_sweep(spec, folder, args.backend, args.workers, args.address, progress)
    except (ImportError, ConnectionError) as exc:  # no Ray; no cluster at --address
        fail(str(exc))
    for note in notes:
        print(f"note: {note}")
    summary = summarize_sweep(rows)
    write_csv(out / f"{stem}.csv", rows)
    write_csv(out / f"{stem}_summary.csv", summary)
    pngs = []
    for name in params:
        png = out / f"{stem}_{name}.png"
        horizon = args.horizon or base.horizon
        title = f"{base.name}: {name} swept, {horizon} slots, {len(seeds)} seeds, mean ± 95 % CI"
        plot_sweep(png, name, summary, title, METRICS)
        pngs.append(png)
    if not args.quiet:
        shown = [{"param": e["param"], "value": e["value"], "method": e["method"],
                  **{c: f"{e[c]:.4g} ± {e[c + '_ci95']:.2g}" for c in METRICS}}
                 for e in summary]  # fmt: skip
        print(format_table(shown))
        print(f"{count[0]} episodes run now, {len(rows) - count[0]} reused; "
              f"{time.perf_counter() - start:.1f} s")  # fmt: skip
    for path in (out / f"{stem}.csv", out / f"{stem}_summary.csv", *pngs):
        print(f"wrote {path}")


def sc_text(base: uavopt.Scenario, params: dict[str, tuple[Any, ...]]) -> str:
    """``calibrated-v1 (n_mt: 6, 10, 14)``."""
    swept = "; ".join(f"{k}: {', '.join(map(str, v))}" for k, v in params.items())
    return f"{base.name} ({swept})"


def register(sub: Any) -> None:
    """Add ``sweep`` to the ``uavopt`` command's subparsers."""
    from uavopt import methods

    from .sweep import BACKENDS

    p = sub.add_parser(
        "sweep",
        help="every method over scenario parameters (resumable; local processes or Ray)",
        description=__doc__.split("\n\n")[2],
    )
    from uavopt.clitools import scenario_flags

    scenario_flags(p)
    p.add_argument("--param", action="append", metavar="NAME=V1,V2,...",
                   help="a parameter and its values, swept on its own (repeatable)")  # fmt: skip
    p.add_argument("--seeds", help="N, A-B or a comma list (default 0-2)")
    p.add_argument("--horizon", type=int, help="slots per episode (default T; --quick 30)")
    p.add_argument("--methods", help="comma list of registered methods ("
                   + methods.describe() + "), shipped policies, policy files, run folders "
                   "and package.module:attribute objects (default all-local,greedy,kmeans); "
                   "a policy path may be a template with {value} (and {param}): one "
                   "policy per point")  # fmt: skip
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local processes (default) or Ray tasks")  # fmt: skip
    p.add_argument("--workers", type=int, default=2,
                   help="local processes or a local Ray instance's CPUs (default 2)")  # fmt: skip
    p.add_argument("--address", help="a running Ray cluster's address (--backend ray)")
    p.add_argument("--quick", action="store_true",
                   help="n_mt 6,10,14, 30 slots, seeds 0-2, the heuristics")  # fmt: skip
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quiet", action="store_true", help="no table, no per-episode lines")
    p.set_defaults(func=_cmd)
