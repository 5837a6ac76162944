"""The ``uavopt`` command. Subcommands are thin wrappers over library functions.

uavopt simulate --scenario calibrated-v1 --policy greedy --seeds 0-4 --out results/
uavopt scenario show calibrated-v1
uavopt scenario dump calibrated-v1 > my.toml
"""

import argparse
import os
import signal
import sys
import threading
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any, NoReturn

from . import methods
from .clitools import (
    SCREEN_COLUMNS,
    cached_episodes,
    episodes_dir,
    episodes_from_args,
    fail,
    output_dir,
    plot_paths,
    report_episodes,
    run_name,
    scenario_flags,
    scenario_from_args,
)
from .io import (
    INTERRUPT_SEEN,
    SAVED,
    WriteError,
    atomic_write_text,
    format_table,
    on_sigint,
)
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
    from .rollout import EPISODE_COLUMNS, run_episode

    sc = scenario_from_args(args)
    seeds, horizon = episodes_from_args(args, sc)
    from .policies import policy_tag, resolve_policy

    try:
        policy = resolve_policy(args.policy, sc)
    except (FileNotFoundError, ValueError) as exc:
        fail(f"--policy: {exc} (or a registered policy: {methods.describe(policies_only=True)})")
    out = output_dir(args.out)
    tag = f"{sc.name}_{policy_tag(args.policy)}"
    # Finished episodes are kept (atomically) and reused when the same run is asked
    # again: the key (uavopt.cache.result_key) covers every scenario parameter, the
    # policy, the horizon and the code.
    from .cache import result_key

    # a learned policy is keyed by its file's bytes
    learned = None if methods.is_registered(args.policy) else args.policy
    ep_dir = episodes_dir(out, f"{tag}_{result_key(sc, args.policy, horizon, policy=learned)}")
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
        # the episode ran to its end (a heuristic has no solver that could stop short)
        return {"seed": seed, "scenario": sc.name, "policy": args.policy, **ep.summary,
                "status": "feasible"}  # fmt: skip

    rows = cached_episodes(
        ep_dir,
        seeds,
        horizon,
        one,
        desc=f"simulate {args.policy}",
        quiet=args.quiet,
        reuse=lambda seed: not plotted(seed),  # a plot needs the episode's paths
        numbers=EPISODE_COLUMNS,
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

    s = sub.add_parser("simulate", help="roll a policy out over episodes")
    scenario_flags(s)
    s.add_argument(
        "--policy",
        default="greedy",
        help=f"a registered policy ({methods.describe(policies_only=True)}), a shipped "
        "learned policy, a run "
        "folder, a policy file or a package.module:attribute object (default greedy)",
    )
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


class _Stdout:
    """``sys.stdout`` that survives its reader going away (``uavopt sweep | head -1``):
    on the first :class:`BrokenPipeError` it points itself and file descriptor 1 at
    ``/dev/null``, so that the command stops printing but finishes writing its
    files."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.lost = False

    def _lose(self) -> None:
        self.lost = True
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, self._stream.fileno())
        except (OSError, ValueError):
            pass
        finally:
            os.close(devnull)
        self._stream = open(os.devnull, "w")  # for the rest of the process

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._lose()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._lose()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _leave(code: int, guard: _Stdout) -> None:
    """End the process with ``code`` at once: flush the output, run the ``atexit``
    handlers (they stop child processes and flush logs), and skip the interpreter's
    teardown of its modules, which takes a second or more of CPU with torch,
    CasADi and matplotlib loaded (every result is already written, atomically)."""
    import atexit

    guard.flush()
    sys.stderr.flush()
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None:  # not CPython: the ordinary exit
        raise SystemExit(code)
    run_exit_handlers()
    guard.flush()
    sys.stderr.flush()
    os._exit(code)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``uavopt`` console script.

    - A closed output pipe (``uavopt sweep ... | head -1``) stops the printing, not
      the command: its files are still written, and it ends as it would have.
    - Ctrl-C (SIGINT) stops any command, prints one line on stderr and exits with
      status 130; every finished result is kept (written atomically, when it ended)
      and no partial one is stored, so the same command resumes where it stopped
      (docs/cache.md). As the console script (``argv`` None) the process then ends
      at once (:func:`_leave`); called with ``argv`` it raises ``SystemExit(130)``.
    - An output that cannot be written (a full disk, no permission) is one line
      naming the file, exit status 2.
    """
    previous = sys.stdout
    guard = sys.stdout = previous if isinstance(previous, _Stdout) else _Stdout(previous)
    INTERRUPT_SEEN.clear()
    # a handler that remembers a Ctrl-C a solver catches (CasADi's IPOPT does), in
    # place of Python's default one (an ignored SIGINT, as in a background job, stays
    # ignored; off the main thread signals are not ours to set)
    ours = (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    if ours:
        signal.signal(signal.SIGINT, on_sigint)
    try:  # the plugins load in build_parser: a Ctrl-C there is caught as well
        args = build_parser().parse_args(argv)
        args.func(args)
    except KeyboardInterrupt:
        kept = "; ".join(f"{amount} in {where}" for where, amount in SAVED.values())
        print(
            "uavopt: interrupted; "
            + (f"kept {kept}" if kept else "results already written are kept")
            + " (rerun the same command to resume where it stopped)",
            file=sys.stderr,
        )
        if argv is None:  # the console script: leave now, not after the teardown
            _leave(130, guard)
        raise SystemExit(130) from None
    except WriteError as exc:
        print(f"uavopt: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except BrokenPipeError:  # a pipe other than stdout (stdout's is handled by _Stdout)
        raise SystemExit(1) from None
    finally:
        guard.flush()  # what is still buffered, while a closed pipe is still handled
        sys.stdout = previous
        if ours:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        INTERRUPT_SEEN.clear()


if __name__ == "__main__":
    main()
