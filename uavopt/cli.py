"""The ``uavopt`` command. Subcommands are thin wrappers over library functions.

uavopt simulate --scenario calibrated-v1 --policy greedy --seeds 0-4 --out results/
uavopt scenario show calibrated-v1
uavopt scenario dump calibrated-v1 > my.toml
"""

import argparse
import hashlib
import json
import os
import sys
import tempfile
import tomllib
from collections.abc import Callable
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, NoReturn

from .io import (
    SAVED,
    atomic_write_text,
    format_table,
    note_saved,
    parse_seeds,
    read_json,
    write_csv,
)
from .policies import POLICIES
from .scenario import (
    DEFAULT_SCENARIO,
    FIELDS,
    PRESETS,
    Scenario,
    ScenarioError,
    dump_scenario,
    load_scenario,
    parameter_table,
)

__all__ = [
    "cached_episodes",
    "episodes_from_args",
    "fail",
    "main",
    "plot_paths",
    "report_episodes",
    "scenario_from_args",
]

SCREEN_COLUMNS = ["seed", "latency", "energy", "similarity", "sem_ok", "violations", "return"]


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line, without the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def fail(message: str) -> NoReturn:
    """Exit with status 2 and a one-line error (for plugin subcommands too)."""
    sys.stderr.write(f"uavopt: error: {message}\n")
    raise SystemExit(2)


def output_dir(path: str | Path, flag: str = "--out") -> Path:
    """The output folder ``path``, created, or a one-line error (exit 2) before any
    work when it cannot hold results: a file on the way, no permission."""
    p = Path(path)
    for part in (p, *p.parents):
        if part.exists() and not part.is_dir():
            fail(f"{flag} {path}: {part} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"{flag} {path}: cannot create the folder ({exc.strerror or exc})")
    try:  # a probe file: permissions, read-only mounts, /proc and the like
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        fail(f"{flag} {path}: cannot write in the folder ({exc.strerror or exc})")
    return p


def output_file(path: str | Path, flag: str) -> Path:
    """A file to be written at the end (``--json``): its folder checked by
    :func:`output_dir` now, so that no work is lost to a bad path."""
    p = Path(path)
    if p.is_dir():
        fail(f"{flag} {path}: a folder, not a file")
    output_dir(p.parent, flag)
    return p


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``["n_mt=14", "eta_unit=db"]`` -> overrides, values read as TOML (bare words
    as strings)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            fail(f"--set takes KEY=VALUE, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare word such as db or coverage
        out[key.strip()] = value
    return out


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """The scenario of ``--scenario`` and ``--set``, or a one-line error."""
    try:
        return load_scenario(args.scenario, **_parse_set(args.set or []))
    except ScenarioError as exc:
        fail(str(exc))


def episodes_from_args(args: argparse.Namespace, sc: Scenario) -> tuple[list[int], int]:
    """The seeds of ``--seeds`` and the slots per episode of ``--horizon`` (default
    the scenario's T), or a one-line error naming the flag (plugin subcommands too)."""
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        fail(f"--seeds: {exc}")
    if args.horizon is not None and args.horizon < 1:
        fail(f"--horizon must be >= 1, got {args.horizon}")
    return seeds, sc.horizon if args.horizon is None else args.horizon


def _cmd_scenario(args: argparse.Namespace) -> None:
    if args.action == "table":
        sys.stdout.write(parameter_table())
        return
    sc = scenario_from_args(args)
    if args.action == "dump":
        sys.stdout.write(dump_scenario(sc))
        return
    rows = [
        {
            "parameter": f.name,
            "value": getattr(sc, f.name),
            "unit": f.metadata["unit"],
            "meaning": f.metadata["doc"],
        }
        for f in FIELDS.values()
    ]
    print(format_table(rows, floatfmt=".6g"))


def plot_paths(
    path: Path,
    sc: Scenario,
    uav: Any,
    mt: Any,
    title: str,
    planned: Any = None,
) -> None:
    """PNG of UAV paths ``(T+1, N, 3)`` and MT tracks ``(T+1, M, 3)`` seen from above;
    ``planned`` (same shape as ``uav``) adds a planner's relaxed plan, dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    for m in range(mt.shape[1]):
        ax.plot(mt[:, m, 0], mt[:, m, 1], color="0.6", lw=0.8)
        ax.plot(mt[-1, m, 0], mt[-1, m, 1], "o", color="0.4", ms=3)
    for n in range(uav.shape[1]):
        (line,) = ax.plot(uav[:, n, 0], uav[:, n, 1], lw=1.8, label=f"UAV {n}")
        ax.plot(uav[0, n, 0], uav[0, n, 1], "s", color=line.get_color())
        ax.plot(uav[-1, n, 0], uav[-1, n, 1], "^", color=line.get_color())
        if planned is not None:
            ax.plot(planned[:, n, 0], planned[:, n, 1], "--", lw=1.0, color=line.get_color())
    ax.set(xlim=(0, sc.area_side), ylim=(0, sc.area_side), xlabel="x [m]", ylabel="y [m]")
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    legend = "■ start ▲ end; grey: MTs" + ("; dashed: plan" if planned is not None else "")
    ax.legend(loc="upper right", fontsize=8, title=legend, title_fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cached_episodes(
    ep_dir: Path,
    seeds: list[int],
    horizon: int,
    run: Callable[[int, Callable[[int], None]], dict[str, Any]],
    desc: str,
    quiet: bool = False,
    reuse: Callable[[int], bool] = lambda seed: True,
) -> list[dict[str, Any]]:
    """One row per seed: ``ep_dir/seed_S.json`` where it exists (and ``reuse(S)``),
    else ``run(S, progress)``, whose row is then stored atomically, last, so that an
    interrupted command loses no finished episode. ``progress(k)`` advances a tqdm
    bar over the slots still to run.
    """
    from tqdm import tqdm

    todo = [s for s in seeds if not (ep_dir / f"seed_{s}.json").exists()]
    bar = tqdm(
        total=len(todo) * horizon, desc=desc, unit="slot", disable=quiet or not todo, leave=False
    )
    rows = []
    for seed in seeds:
        cached = ep_dir / f"seed_{seed}.json"
        if cached.exists() and reuse(seed):
            rows.append(read_json(cached))
            continue
        row = run(seed, bar.update)
        atomic_write_text(cached, json.dumps(row))
        rows.append(row)
        done = sum((ep_dir / f"seed_{s}.json").exists() for s in seeds)
        note_saved("episodes", ep_dir, f"{done} of {len(seeds)} episodes")
    bar.close()
    return rows


def run_name(tag: str, *identity: Any) -> str:
    """``tag`` and 8 hex digits of a hash of the run's identity (the scenario's
    content, policy or method, horizon, seeds, options): the stem of a run's summary
    files, so that two different runs never write the same file and the same run
    rewrites its own."""
    blob = json.dumps(identity, sort_keys=True, default=str).encode()
    return f"{tag}_{hashlib.sha256(blob).hexdigest()[:8]}"


def report_episodes(
    rows: list[dict[str, Any]], csv_path: Path, header: str, columns: list[str], quiet: bool
) -> None:
    """Write the episode rows to ``csv_path``; unless ``quiet``, print ``header`` and a
    table of ``columns``."""
    write_csv(csv_path, rows)
    if not quiet:
        print(header)
        print(format_table([{c: r[c] for c in columns} for r in rows]))
    print(f"wrote {csv_path}")


def _cmd_simulate(args: argparse.Namespace) -> None:
    from .rollout import run_episode

    sc = scenario_from_args(args)
    seeds, horizon = episodes_from_args(args, sc)
    policy = POLICIES[args.policy]
    out = output_dir(args.out)
    tag = f"{sc.name}_{args.policy}"
    # Finished episodes are kept (atomically) and reused when the same run is asked
    # again: the key covers every scenario parameter, the policy and the horizon.
    key = hashlib.sha256(
        json.dumps([sc.to_dict(), args.policy, horizon], sort_keys=True).encode()
    ).hexdigest()[:16]
    ep_dir = out / "episodes" / f"{tag}_{key}"
    name = run_name(tag, sc.to_dict(), args.policy, horizon, seeds)
    toml = out / f"{name}_scenario.toml"
    atomic_write_text(toml, dump_scenario(sc))
    print(f"wrote {toml}")

    def plotted(seed: int) -> bool:  # the first seed's paths, when --plot
        return bool(args.plot) and seed == seeds[0]

    def one(seed: int, progress: Callable[[int], None]) -> dict[str, Any]:
        want_plot = plotted(seed)
        ep = run_episode(sc, policy, seed, horizon, record=want_plot, progress=progress)
        if want_plot:
            png = out / f"{name}_seed{seed}_paths.png"
            title = f"{sc.name}, policy {args.policy}, seed {seed}, {horizon} slots"
            plot_paths(png, sc, ep.uav_path, ep.mt_path, title)
            print(f"wrote {png} (the first seed's paths)")
        return {"seed": seed, "scenario": sc.name, "policy": args.policy, **ep.summary}

    rows = cached_episodes(
        ep_dir,
        seeds,
        horizon,
        one,
        desc=f"simulate {args.policy}",
        quiet=args.quiet,
        reuse=lambda seed: not plotted(seed),  # a plot needs the episode's paths
    )
    report_episodes(
        rows,
        out / f"{name}.csv",
        f"scenario {sc.name}, policy {args.policy}, {horizon} slots per episode",
        SCREEN_COLUMNS,
        args.quiet,
    )


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="uavopt", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def scenario_flags(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--scenario",
            default=DEFAULT_SCENARIO,
            help=f"preset ({', '.join(PRESETS)}) or a TOML file (default {DEFAULT_SCENARIO})",
        )
        q.add_argument(
            "--set",
            action="append",
            metavar="KEY=VALUE",
            help="override a scenario parameter (repeatable), e.g. --set n_mt=14",
        )

    s = sub.add_parser("simulate", help="roll heuristic policies out over episodes")
    scenario_flags(s)
    s.add_argument("--policy", choices=sorted(POLICIES), default="greedy")
    s.add_argument("--seeds", default="0-4", help="N, A-B or a comma list (default 0-4)")
    s.add_argument("--horizon", type=int, help="slots per episode (default: the scenario's T)")
    s.add_argument("--out", default="results", help="output folder (default results/)")
    s.add_argument(
        "--plot", action="store_true", help="PNG of the first seed's UAV paths and MT tracks"
    )
    s.add_argument("--quiet", action="store_true", help="no table, no progress bar")
    s.set_defaults(func=_cmd_simulate)

    c = sub.add_parser("scenario", help="show or dump a scenario, or the parameter table")
    c.add_argument("action", choices=["show", "dump", "table"])
    c.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    c.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter")
    c.set_defaults(func=_cmd_scenario)
    # Subcommands of other packages (solvers, rl) arrive as plugins, so that uavopt
    # itself never imports them.
    for ep in entry_points(group="uavopt.commands"):
        ep.load()(sub)
    return p


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``uavopt`` console script.

    A closed output pipe (``uavopt scenario show | head``) ends the command quietly
    (exit 1, as Python's documentation recommends), and Ctrl-C with one line on
    stderr (exit 130) instead of a traceback; results already written stay (every
    file is written atomically) and simulate, train and solve resume when rerun."""
    try:  # the plugins load in build_parser: a Ctrl-C there is caught as well
        args = build_parser().parse_args(argv)
        args.func(args)
    except BrokenPipeError:
        # the reader is gone: point stdout at devnull so the exit's flush is quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        raise SystemExit(1) from None
    except KeyboardInterrupt:
        kept = "; ".join(f"{amount} in {where}" for where, amount in SAVED.values())
        print(
            "uavopt: interrupted; "
            + (f"kept {kept}" if kept else "results already written are kept")
            + " (rerun the same command to resume where it stopped)",
            file=sys.stderr,
        )
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
