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
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, NoReturn

from .clitools import (
    SCREEN_COLUMNS,
    cached_episodes,
    episodes_from_args,
    output_dir,
    plot_paths,
    report_episodes,
    run_name,
    scenario_flags,
    scenario_from_args,
)
from .io import (
    SAVED,
    atomic_write_text,
    format_table,
)
from .policies import POLICIES
from .scenario import (
    DEFAULT_SCENARIO,
    FIELDS,
    dump_scenario,
    parameter_table,
)

__all__ = ["build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line, without the usage block."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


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
