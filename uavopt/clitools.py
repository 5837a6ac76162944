"""Helpers for ``uavopt`` subcommands, the plugins' (``solvers``, ``rl``) included.

A subcommand reads its scenario (:func:`scenario_from_args`) and episodes
(:func:`episodes_from_args`), checks its output paths (:func:`output_dir`,
:func:`output_file`), keeps finished episodes across interruptions
(:func:`cached_episodes`), names its files after what made them (:func:`run_name`),
reports (:func:`report_episodes`, :func:`plot_paths`) and fails in one line
(:func:`fail`). ``uavopt.cli`` holds the command itself.
"""

import argparse
import hashlib
import json
import sys
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from .io import (
    atomic_write_text,
    format_table,
    note_saved,
    parse_seeds,
    read_json,
    write_csv,
)
from .scenario import DEFAULT_SCENARIO, PRESETS, Scenario, ScenarioError, load_scenario

__all__ = [
    "SCREEN_COLUMNS",
    "cached_episodes",
    "episodes_from_args",
    "fail",
    "output_dir",
    "output_file",
    "parse_value",
    "plot_paths",
    "report_episodes",
    "run_name",
    "scenario_flags",
    "scenario_from_args",
]

#: The columns of the per-episode table on screen.
SCREEN_COLUMNS = ["seed", "latency", "energy", "similarity", "sem_ok", "violations", "return"]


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


def parse_value(raw: str) -> Any:
    """A parameter value typed on the command line, read as TOML (``14``, ``5e6``,
    ``true``); a bare word such as ``db`` or ``coverage`` stays a string."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _parse_set(items: list[str]) -> dict[str, Any]:
    """``["n_mt=14", "eta_unit=db"]`` -> overrides (:func:`parse_value`)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            fail(f"--set takes KEY=VALUE, got {item!r}")
        out[key.strip()] = parse_value(raw)
    return out


def scenario_flags(p: argparse.ArgumentParser) -> None:
    """Add ``--scenario`` and ``--set``, the flags :func:`scenario_from_args` reads."""
    p.add_argument(
        "--scenario",
        default=DEFAULT_SCENARIO,
        help=f"preset ({', '.join(PRESETS)}) or a TOML file (default {DEFAULT_SCENARIO})",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario parameter (repeatable), e.g. --set n_mt=14",
    )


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
